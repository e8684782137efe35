package com.kuka.roboticsAPI.motionModel;

import com.kuka.roboticsAPI.conditionModel.ICondition;

// Issue 27 stub: what linRel(..) returns. Public Sunrise applications:
// gripper.move(linRel(0, 0, 150, tcpFrame).setCartVelocity(40).breakWhen(touch)).
public class RelativeLIN implements IMotion {
    public RelativeLIN setCartVelocity(double mmPerSecond) {
        return this;
    }

    public RelativeLIN breakWhen(ICondition condition) {
        return this;
    }
}
