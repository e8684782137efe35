package com.kuka.roboticsAPI.geometricModel.math;

public final class Transformation implements ITransformation {
    public static Transformation ofDeg(double x, double y, double z, double a, double b,
                                       double c) {
        return new Transformation();
    }
}
