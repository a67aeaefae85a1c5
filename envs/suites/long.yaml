# LIBERO-Long counterpart: ten two-stage tasks composed of the goal suite's skills, in the goal scene.
suite: long
scene_from: goal
horizon: 300
tasks:
  - {name: both_cubes_in_basket, instruction: put both the red cube and the green cube in the basket,
     success: [[in, red_cube, basket], [in, green_cube, basket]],
     plan: [[pick_place, red_cube, basket, [-0.025, 0.0]], [pick_place, green_cube, basket, [0.025, 0.0]]]}
  - {name: open_drawer_put_red_inside, instruction: open the drawer and put the red cube inside it,
     success: [[opened, drawer, 0.05], [in, red_cube, drawer]],
     plan: [[open, drawer], [pick_place, red_cube, drawer]]}
  - {name: red_on_plate_press_button, instruction: put the red cube on the plate and press the button,
     success: [["on", red_cube, plate], [pressed, button]],
     plan: [[pick_place, red_cube, plate], [press, button]]}
  - {name: red_in_basket_green_on_plate, instruction: put the red cube in the basket and the green cube on the plate,
     success: [[in, red_cube, basket], ["on", green_cube, plate]],
     plan: [[pick_place, red_cube, basket], [pick_place, green_cube, plate]]}
  - {name: press_button_open_drawer, instruction: press the button and open the drawer,
     success: [[pressed, button], [opened, drawer, 0.05]],
     plan: [[press, button], [open, drawer]]}
  - {name: open_drawer_put_green_inside, instruction: open the drawer and put the green cube inside it,
     success: [[opened, drawer, 0.05], [in, green_cube, drawer]],
     plan: [[open, drawer], [pick_place, green_cube, drawer]]}
  - {name: both_cubes_on_plate, instruction: put both the red cube and the green cube on the plate,
     success: [["on", red_cube, plate], ["on", green_cube, plate]],
     plan: [[pick_place, red_cube, plate, [-0.027, 0.0]], [pick_place, green_cube, plate, [0.027, 0.0]]]}
  - {name: blue_in_basket_press_button, instruction: put the blue block in the basket and press the button,
     success: [[in, blue_block, basket], [pressed, button]],
     plan: [[pick_place, blue_block, basket], [press, button]]}
  - {name: stack_red_on_green_blue_on_plate, instruction: stack the red cube on the green cube and put the blue block on the plate,
     success: [["on", red_cube, green_cube], ["on", blue_block, plate]],
     plan: [[pick_place, red_cube, green_cube], [pick_place, blue_block, plate]]}
  - {name: green_in_basket_red_on_plate, instruction: put the green cube in the basket and the red cube on the plate,
     success: [[in, green_cube, basket], ["on", red_cube, plate]],
     plan: [[pick_place, green_cube, basket], [pick_place, red_cube, plate]]}
