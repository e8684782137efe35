package com.kuka.roboticsAPI.applicationModel;

public abstract class RoboticsAPIApplication {
    public void initialize() {
    }

    public abstract void run();

    public ITaskLogger getLogger() {
        return null;
    }

    public IApplicationContext getContext() {
        return new IApplicationContext();
    }
}
