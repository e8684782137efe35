package com.kuka.roboticsAPI.motionModel;

import com.kuka.roboticsAPI.conditionModel.ICondition;
import com.kuka.roboticsAPI.motionModel.controlModeModel.IMotionControlMode;

public class MotionBatch implements IMotion {
    public MotionBatch(IMotion... motions) {
    }

    public MotionBatch setBlendingRel(double blending) {
        return this;
    }

    // Issue 27. Source: libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) lines 369-397 (motionBatch.breakWhen(conditions),
    // tool.move(motionBatch.setMode(controlMode))).
    public MotionBatch breakWhen(ICondition condition) {
        return this;
    }

    public MotionBatch setMode(IMotionControlMode mode) {
        return this;
    }
}
