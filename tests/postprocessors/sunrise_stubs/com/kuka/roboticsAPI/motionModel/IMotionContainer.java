package com.kuka.roboticsAPI.motionModel;

import com.kuka.roboticsAPI.executionModel.IFiredConditionInfo;

public interface IMotionContainer {
    // Issue 27. Source: libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) (IFiredConditionInfo firedInfo = ...) and public Sunrise
    // applications (motion.getFiredBreakConditionInfo() == null: no contact).
    IFiredConditionInfo getFiredBreakConditionInfo();
}
