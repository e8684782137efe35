package com.kuka.roboticsAPI.executionModel;

// Issue 27 stub. Source: libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) line 22 (import) and line 1574; null when no break condition
// fired (public Sunrise applications test getFiredBreakConditionInfo() == null).
public interface IFiredConditionInfo {
}
