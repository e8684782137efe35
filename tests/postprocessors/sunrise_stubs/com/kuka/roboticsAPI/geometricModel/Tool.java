package com.kuka.roboticsAPI.geometricModel;

import com.kuka.roboticsAPI.geometricModel.math.ITransformation;

public class Tool {
    public Tool(String name) {
    }

    public Tool(String name, LoadData loadData) {
    }

    public void attachTo(ObjectFrame parent) {
    }

    public void attachTo(ObjectFrame parent, ITransformation transformation) {
    }

    public ObjectFrame getDefaultMotionFrame() {
        return null;
    }
}
