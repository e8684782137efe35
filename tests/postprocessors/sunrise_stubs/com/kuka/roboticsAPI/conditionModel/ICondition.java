package com.kuka.roboticsAPI.conditionModel;

// Issue 27 stub. Source: libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) line 14 (import), methGetConditions (or()).
public interface ICondition {
    ICondition or(ICondition other);
}
