package com.kuka.roboticsAPI.geometricModel;

public class LoadData {
    public LoadData() {
    }

    public void setMass(double mass) {
    }

    public void setCenterOfMass(double x, double y, double z) {
    }
}
