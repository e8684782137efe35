package com.kuka.roboticsAPI.geometricModel;

public class ObjectFrame extends AbstractFrame {
}
