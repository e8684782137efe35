package com.kuka.roboticsAPI.motionModel.controlModeModel;

import com.kuka.roboticsAPI.geometricModel.CartDOF;

// Issue 27 stub. Sources: iiwa_stack (github.com/IFL-CAMP/iiwa_stack, iiwa_ros_java/src/de/tum/in/camp/kuka/ros/ControlModeHandler.java) buildCartesianImpedanceControlMode (new
// CartesianImpedanceControlMode(), parametrize(CartDOF.X).setStiffness(..), setDamping(..),
// setMaxControlForce(x, y, z, a, b, c, stop), setMaxPathDeviation(x, y, z, a, b, c));
// libiiwa (github.com/Toni-SM/libiiwa @ a17a491, java/src/application/LibIiwa.java) lines 665-898 (parametrize(CartDOF.Z).setAdditionalControlForce(f),
// setMaxControlForce(.., addStopCondition)); public Sunrise applications chain
// parametrize(CartDOF.Z).setStiffness(k).setAdditionalControlForce(f) and use
// parametrize(CartDOF.ALL).setDamping(0.7). The builder's class name is not used by the
// generated code (calls are chained) and is a stand-in here.
public class CartesianImpedanceControlMode implements IMotionControlMode {
    public CartesianImpedanceControlMode() {
    }

    public CartImpBuilder parametrize(CartDOF... dofs) {
        return new CartImpBuilder();
    }

    public void setMaxControlForce(double x, double y, double z, double a, double b,
            double c, boolean addStopCondition) {
    }

    public void setMaxPathDeviation(double x, double y, double z, double a, double b,
            double c) {
    }

    public static class CartImpBuilder {
        public CartImpBuilder setStiffness(double stiffness) {
            return this;
        }

        public CartImpBuilder setDamping(double damping) {
            return this;
        }

        public CartImpBuilder setAdditionalControlForce(double force) {
            return this;
        }
    }
}
