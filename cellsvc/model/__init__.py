"""Pydantic v2 schemas of the product: validated values passed between every layer."""

from cellsvc.model.cell import (
    Box,
    Cell,
    CollisionObject,
    Cylinder,
    ExternalAxis,
    Limits,
    MeshShape,
    Sphere,
    Tool,
)
from cellsvc.model.path import ManufacturingPath, Segment
from cellsvc.model.process import AXES, AxisTolerance, CollisionSpec, ProcessSpec
from cellsvc.model.robot import BuiltinRobotSpec, DHJoint, DHRobotSpec, RobotSpec, URDFRobotSpec

__all__ = [
    "AXES",
    "AxisTolerance",
    "Box",
    "BuiltinRobotSpec",
    "Cell",
    "CollisionObject",
    "CollisionSpec",
    "Cylinder",
    "DHJoint",
    "DHRobotSpec",
    "ExternalAxis",
    "Limits",
    "ManufacturingPath",
    "MeshShape",
    "ProcessSpec",
    "RobotSpec",
    "Segment",
    "Sphere",
    "Tool",
    "URDFRobotSpec",
]
