package com.kuka.roboticsAPI.geometricModel.math;

// Issue 27 stub. ofTranslation(x, y, z) in mm: public Sunrise applications (e.g. the
// OpenIGTLink LBR state-machine application: new LoadData(0.0,
// MatrixTransformation.ofTranslation(0, 0, 0), Inertia.ZERO)).
public final class MatrixTransformation implements ITransformation {
    public static MatrixTransformation ofTranslation(double x, double y, double z) {
        return new MatrixTransformation();
    }
}
