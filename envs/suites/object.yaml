# LIBERO-Object counterpart: the same pick-and-place into a basket, ten different target objects, each
# among two distractors; objects a task does not place are parked off the table.
suite: object
camera: {pos: [0.0, -0.62, 0.52], target: [0.0, 0.04, 0.0], fov: 58}
objects:
  - {name: basket, kind: basket, color: brown, size: [0.055, 0.055, 0.03], pos: [0.15, 0.1]}
  - {name: red_cube, kind: cube, color: red, size: [0.02, 0.02, 0.02]}
  - {name: green_cube, kind: cube, color: green, size: [0.02, 0.02, 0.02]}
  - {name: yellow_cube, kind: cube, color: yellow, size: [0.02, 0.02, 0.02]}
  - {name: white_cube, kind: cube, color: white, size: [0.024, 0.024, 0.024]}
  - {name: orange_ball, kind: sphere, color: orange, size: [0.022]}
  - {name: pink_ball, kind: sphere, color: pink, size: [0.019]}
  - {name: purple_block, kind: block, color: purple, size: [0.035, 0.018, 0.018]}
  - {name: black_block, kind: block, color: black, size: [0.018, 0.018, 0.03]}
  - {name: cyan_capsule, kind: capsule, color: cyan, size: [0.017, 0.03]}
  - {name: blue_cube, kind: cube, color: blue, size: [0.017, 0.017, 0.017]}
jitter: {xy: 0.015, yaw: 0.3}
horizon: 160
# target at one of three spots; distractors at the other two spots
tasks:
  - {name: red_cube, instruction: pick up the red cube and place it in the basket,
     layout: {red_cube: [-0.1, -0.05], green_cube: [0.05, -0.1], orange_ball: [-0.18, 0.12]},
     success: [[in, red_cube, basket]], plan: [[pick_place, red_cube, basket]]}
  - {name: green_cube, instruction: pick up the green cube and place it in the basket,
     layout: {green_cube: [-0.1, -0.05], purple_block: [0.05, -0.1], yellow_cube: [-0.18, 0.12]},
     success: [[in, green_cube, basket]], plan: [[pick_place, green_cube, basket]]}
  - {name: yellow_cube, instruction: pick up the yellow cube and place it in the basket,
     layout: {yellow_cube: [-0.05, -0.08], white_cube: [-0.18, 0.1], cyan_capsule: [0.06, -0.12]},
     success: [[in, yellow_cube, basket]], plan: [[pick_place, yellow_cube, basket]]}
  - {name: white_cube, instruction: pick up the white cube and place it in the basket,
     layout: {white_cube: [-0.1, -0.05], pink_ball: [0.05, -0.1], black_block: [-0.18, 0.12]},
     success: [[in, white_cube, basket]], plan: [[pick_place, white_cube, basket]]}
  - {name: orange_ball, instruction: pick up the orange ball and place it in the basket,
     layout: {orange_ball: [-0.05, -0.08], red_cube: [-0.18, 0.1], blue_cube: [0.06, -0.12]},
     success: [[in, orange_ball, basket]], plan: [[pick_place, orange_ball, basket]]}
  - {name: pink_ball, instruction: pick up the pink ball and place it in the basket,
     layout: {pink_ball: [-0.1, -0.05], orange_ball: [0.05, -0.1], green_cube: [-0.18, 0.12]},
     success: [[in, pink_ball, basket]], plan: [[pick_place, pink_ball, basket]]}
  - {name: purple_block, instruction: pick up the purple block and place it in the basket,
     layout: {purple_block: [-0.05, -0.08], black_block: [-0.18, 0.1], yellow_cube: [0.06, -0.12]},
     success: [[in, purple_block, basket]], plan: [[pick_place, purple_block, basket]]}
  - {name: black_block, instruction: pick up the black block and place it in the basket,
     layout: {black_block: [-0.1, -0.05], cyan_capsule: [0.05, -0.1], white_cube: [-0.18, 0.12]},
     success: [[in, black_block, basket]], plan: [[pick_place, black_block, basket]]}
  - {name: cyan_capsule, instruction: pick up the cyan capsule and place it in the basket,
     layout: {cyan_capsule: [-0.05, -0.08], blue_cube: [-0.18, 0.1], red_cube: [0.06, -0.12]},
     success: [[in, cyan_capsule, basket]], plan: [[pick_place, cyan_capsule, basket]]}
  - {name: blue_cube, instruction: pick up the blue cube and place it in the basket,
     layout: {blue_cube: [-0.1, -0.05], pink_ball: [0.05, -0.1], purple_block: [-0.18, 0.12]},
     success: [[in, blue_cube, basket]], plan: [[pick_place, blue_cube, basket]]}
