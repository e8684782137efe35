package com.kuka.roboticsAPI.motionModel;

public class MotionBatch implements IMotion {
    public MotionBatch(IMotion... motions) {
    }

    public MotionBatch setBlendingRel(double blending) {
        return this;
    }
}
