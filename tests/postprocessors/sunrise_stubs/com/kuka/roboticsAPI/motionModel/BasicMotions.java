package com.kuka.roboticsAPI.motionModel;

import com.kuka.roboticsAPI.deviceModel.JointPosition;
import com.kuka.roboticsAPI.geometricModel.AbstractFrame;

public final class BasicMotions {
    private BasicMotions() {
    }

    public static PTP ptp(JointPosition target) {
        return new PTP(target);
    }

    public static PTP ptp(double a1, double a2, double a3, double a4, double a5, double a6,
            double a7) {
        return new PTP(new JointPosition(a1, a2, a3, a4, a5, a6, a7));
    }

    // Issue 27: relative linear motion (mm) in the given frame. Public Sunrise applications:
    // linRel(0, 0, 150, gripper.getFrame("/TCP")), linRel(0, 0, -500, World...getRootFrame()).
    public static RelativeLIN linRel(double x, double y, double z, AbstractFrame frame) {
        return new RelativeLIN();
    }
}
