package com.kuka.roboticsAPI.motionModel.controlModeModel;

// Issue 27 stub. Source: libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) line 34, iiwa_stack (github.com/IFL-CAMP/iiwa_stack, iiwa_ros_java/src/de/tum/in/camp/kuka/ros/ControlModeHandler.java) (imports).
public interface IMotionControlMode {
}
