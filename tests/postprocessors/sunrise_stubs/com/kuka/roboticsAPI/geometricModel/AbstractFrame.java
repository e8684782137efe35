package com.kuka.roboticsAPI.geometricModel;

// Issue 27 stub: the frame type of linRel(x, y, z, frame) and of force conditions. Public
// Sunrise applications pass an ObjectFrame (tool.getFrame("/TCP")) and World's root frame
// to linRel; that ObjectFrame extends AbstractFrame is KUKA's class hierarchy as documented
// (not visible in the public sources: treated as an assumption).
public abstract class AbstractFrame {
}
