package com.kuka.roboticsAPI.geometricModel.physics;

// Issue 27 stub. The class and Inertia.ZERO appear in public Sunrise applications (the
// LoadData(mass, centre of mass, inertia) constructor). UNCERTAIN: the constructor with the
// three principal moments (kg m^2) is taken from KUKA's documentation of the class, not
// from public code; check it against the Sunrise version in use.
public class Inertia {
    public static final Inertia ZERO = new Inertia(0.0, 0.0, 0.0);

    public Inertia(double jx, double jy, double jz) {
    }
}
