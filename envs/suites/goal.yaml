# LIBERO-Goal counterpart: one fixed scene, ten different goals.
# Coordinates in metres; table top z = 0; -y is towards the robot and the camera.
suite: goal
camera: {pos: [0.0, -0.62, 0.52], target: [0.0, 0.06, 0.0], fov: 58}
objects:
  - {name: plate, kind: plate, color: white, size: [0.06, 0.06, 0.005]}
  - {name: red_cube, kind: cube, color: red, size: [0.02, 0.02, 0.02]}
  - {name: green_cube, kind: cube, color: green, size: [0.02, 0.02, 0.02]}
  - {name: blue_block, kind: block, color: blue, size: [0.035, 0.018, 0.018]}
  - {name: basket, kind: basket, color: brown, size: [0.055, 0.055, 0.03], pos: [0.2, 0.12]}
  - {name: drawer, kind: drawer, color: brown, size: [0.06, 0.05, 0.025], pos: [-0.2, 0.2]}
  - {name: button, kind: button, color: red, size: [0.02, 0.02, 0.008], pos: [0.22, -0.1]}
# Regions keep open fingers (4.5 cm either side of a grasped object) clear of the other objects.
regions:  # initial placement of every movable object: x, y ranges (centre) and yaw range
  plate: {x: [-0.02, 0.02], y: [0.15, 0.17], yaw: [0, 0]}
  red_cube: {x: [-0.08, -0.03], y: [-0.12, -0.06], yaw: [-0.4, 0.4]}
  green_cube: {x: [0.03, 0.08], y: [-0.12, -0.06], yaw: [-0.4, 0.4]}
  blue_block: {x: [-0.03, 0.03], y: [0.015, 0.03], yaw: [-0.2, 0.2]}
horizon: 160
tasks:
  - {name: red_cube_on_plate, instruction: put the red cube on the plate,
     success: [["on", red_cube, plate]], plan: [[pick_place, red_cube, plate]]}
  - {name: green_cube_in_basket, instruction: put the green cube in the basket,
     success: [[in, green_cube, basket]], plan: [[pick_place, green_cube, basket]]}
  - {name: open_drawer, instruction: open the drawer,
     success: [[opened, drawer, 0.05]], plan: [[open, drawer]]}
  - {name: press_button, instruction: press the button,
     success: [[pressed, button]], plan: [[press, button]]}
  - {name: stack_red_on_green, instruction: stack the red cube on the green cube,
     success: [["on", red_cube, green_cube]], plan: [[pick_place, red_cube, green_cube]]}
  - {name: push_blue_block_left, instruction: push the blue block to the left side of the table,
     success: [[at, blue_block, [-0.3, -0.12, -0.06, 0.09]]], plan: [[push, blue_block, [-0.15, 0.015]]]}
  - {name: blue_block_on_plate, instruction: put the blue block on the plate,
     success: [["on", blue_block, plate]], plan: [[pick_place, blue_block, plate]]}
  - {name: red_cube_in_basket, instruction: put the red cube in the basket,
     success: [[in, red_cube, basket]], plan: [[pick_place, red_cube, basket]]}
  - {name: stack_green_on_red, instruction: stack the green cube on the red cube,
     success: [["on", green_cube, red_cube]], plan: [[pick_place, green_cube, red_cube]]}
  - {name: green_cube_on_plate, instruction: put the green cube on the plate,
     success: [["on", green_cube, plate]], plan: [[pick_place, green_cube, plate]]}
