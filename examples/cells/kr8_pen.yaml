# A KUKA KR8 R1620 drawing cell with a 150 mm pen: the API's cell body (POST /v1/cells
# {"name": ..., "body": <this>}), usable as is by `cellsvc plan` and `cellsvc job submit`.
# Units are SI (m, rad). Transforms are 4x4 homogeneous matrices, rows first.
name: kr8-pen-cell
robot: kuka_kr8_r1620            # built-in; or a custom robot spec (kind: dh | urdf)
base: [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]   # H_W_B ($ROBROOT)
tool:
  name: pen
  controller_index: 1            # TOOL_DATA[1]
  # H_E_T: pen along the flange normal (KUKA flange x), TCP 150 mm out; z_T = tool axis
  tcp: [[0, 0, 1, 0.15], [0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1]]
# H_W_P: the workpiece frame 0.9 m in front of the robot, 0.3 m up
workpiece_pose: [[1, 0, 0, 0.9], [0, 1, 0, 0], [0, 0, 1, 0.3], [0, 0, 0, 1]]
base_controller_index: 1         # BASE_DATA[1]
mounting: flange                 # tool on the flange (2.9); "stationary" for (2.10)
obstacles: []                    # e.g. {name: table, shape: {type: box, size: [1, 1, 0.1]}, pose: ...}
# home configuration A1..A6 in rad (0, -90, 90, 0, 45, 0 deg)
home: [0.0, -1.5707963267948966, 1.5707963267948966, 0.0, 0.7853981633974483, 0.0]
