# LIBERO-Spatial counterpart: two identical blue cubes; the instruction picks one by its spatial relation
# to landmarks, and each task has its own layout. Success: that cube on the plate. Objects a task does not
# place are parked off the table.
suite: spatial
camera: {pos: [0.0, -0.62, 0.52], target: [0.0, 0.04, 0.0], fov: 58}
objects:
  - {name: plate, kind: plate, color: white, size: [0.06, 0.06, 0.005]}
  - {name: red_block, kind: block, color: red, size: [0.03, 0.015, 0.015]}
  - {name: yellow_block, kind: block, color: yellow, size: [0.03, 0.015, 0.015]}
  - {name: green_box, kind: block, color: green, size: [0.04, 0.04, 0.02]}
  - {name: blue_cube_a, kind: cube, color: blue, size: [0.02, 0.02, 0.02]}
  - {name: blue_cube_b, kind: cube, color: blue, size: [0.02, 0.02, 0.02]}
jitter: {xy: 0.012, yaw: 0.35}  # every placement below is a centre [x, y] (or [x, y, z]) +- this jitter
horizon: 160
tasks:
  - name: between_plate_and_red_block
    instruction: pick up the blue cube between the plate and the red block and place it on the plate
    layout: {plate: [-0.16, 0.08], red_block: [0.15, 0.08], blue_cube_a: [0.0, 0.08], blue_cube_b: [0.02, -0.1]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: next_to_yellow_block
    instruction: pick up the blue cube next to the yellow block and place it on the plate
    layout: {plate: [0.0, 0.14], yellow_block: [0.16, -0.05], blue_cube_a: [0.08, -0.05], blue_cube_b: [-0.15, -0.05]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: in_front_of_plate
    instruction: pick up the blue cube in front of the plate and place it on the plate
    layout: {plate: [0.0, 0.13], blue_cube_a: [0.0, 0.0], blue_cube_b: [0.19, 0.14], red_block: [-0.16, -0.06]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: on_green_box
    instruction: pick up the blue cube on the green box and place it on the plate
    layout: {plate: [0.0, 0.14], green_box: [0.13, -0.02], blue_cube_a: [0.13, -0.02, 0.061], blue_cube_b: [-0.13, -0.02]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: next_to_green_box
    instruction: pick up the blue cube next to the green box and place it on the plate
    layout: {plate: [0.1, 0.14], green_box: [-0.13, 0.02], blue_cube_a: [-0.04, 0.02], blue_cube_b: [0.16, -0.08]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: left_of_red_block
    instruction: pick up the blue cube to the left of the red block and place it on the plate
    layout: {plate: [0.0, 0.14], red_block: [0.0, -0.03], blue_cube_a: [-0.1, -0.03], blue_cube_b: [0.1, -0.03]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: right_of_yellow_block
    instruction: pick up the blue cube to the right of the yellow block and place it on the plate
    layout: {plate: [-0.05, 0.14], yellow_block: [0.02, -0.03], blue_cube_a: [0.12, -0.03], blue_cube_b: [-0.08, -0.03]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: table_center
    instruction: pick up the blue cube at the center of the table and place it on the plate
    layout: {plate: [-0.16, 0.14], blue_cube_a: [0.0, 0.02], blue_cube_b: [0.2, -0.1], yellow_block: [0.17, 0.12]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: closest_to_robot
    instruction: pick up the blue cube closest to the robot and place it on the plate
    layout: {plate: [0.15, 0.14], blue_cube_a: [0.04, -0.12], blue_cube_b: [-0.06, 0.07], green_box: [-0.17, -0.05]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
  - name: behind_red_block
    instruction: pick up the blue cube behind the red block and place it on the plate
    layout: {plate: [0.15, 0.15], red_block: [-0.06, -0.06], blue_cube_a: [-0.06, 0.05], blue_cube_b: [0.1, -0.06]}
    success: [["on", blue_cube_a, plate]]
    plan: [[pick_place, blue_cube_a, plate]]
