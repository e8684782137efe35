package com.kuka.roboticsAPI.geometricModel.math;

// Issue 27 stub. Source: libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) line 24 (import) and lines 205-214 (X, Y, Z).
public enum CoordinateAxis {
    X, Y, Z
}
