package com.kuka.roboticsAPI.geometricModel.math;

public interface ITransformation {
}
