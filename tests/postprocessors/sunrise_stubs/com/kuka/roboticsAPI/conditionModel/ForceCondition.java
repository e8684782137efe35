package com.kuka.roboticsAPI.conditionModel;

import com.kuka.roboticsAPI.geometricModel.AbstractFrame;
import com.kuka.roboticsAPI.geometricModel.math.CoordinateAxis;

// Issue 27 stub. Source: libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) line 606
// (ForceCondition.createNormalForceCondition(lbr.getFlange(), axis, threshold, tolerance))
// and public Sunrise applications (createNormalForceCondition(tcp, CoordinateAxis.Z, 30)).
public class ForceCondition implements ICondition {
    public static ForceCondition createNormalForceCondition(AbstractFrame frame,
            CoordinateAxis axis, double threshold) {
        return new ForceCondition();
    }

    public static ForceCondition createNormalForceCondition(AbstractFrame frame,
            CoordinateAxis axis, double threshold, double tolerance) {
        return new ForceCondition();
    }

    public ICondition or(ICondition other) {
        return this;
    }
}
