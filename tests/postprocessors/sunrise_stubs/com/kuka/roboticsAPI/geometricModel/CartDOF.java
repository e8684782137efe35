package com.kuka.roboticsAPI.geometricModel;

// Issue 27 stub. Source: libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) lines 229-248 (CartDOF.X .. C, TRANSL, ROT, ALL) and
// iiwa_stack (github.com/IFL-CAMP/iiwa_stack, iiwa_ros_java/src/de/tum/in/camp/kuka/ros/ControlModeHandler.java).
public enum CartDOF {
    X, Y, Z, A, B, C, TRANSL, ROT, ALL
}
