# ViTaL phase plans for the pipette transfer task (paper App. A.3): dispense at the commanded cup
# (tactile "grasp lightly" until the visual reward passes 0.7, then "grasp heavily" held for 40 steps),
# then return the dropper to the red cup.
task: pipette
plans:
  - instruction: "transfer the liquid to the yellow cup and return"
    phases:
      - {visual: "transfer the liquid to the yellow cup", tactile: "grasp lightly", advance: {visual_threshold: 0.7}}
      - {visual: "transfer the liquid to the yellow cup", tactile: "grasp heavily", advance: {hold_steps: 40}}
      - {visual: "put the dropper back to the red cup", tactile: "grasp lightly"}
  - instruction: "transfer the liquid to the blue cup and return"
    phases:
      - {visual: "transfer the liquid to the blue cup", tactile: "grasp lightly", advance: {visual_threshold: 0.7}}
      - {visual: "transfer the liquid to the blue cup", tactile: "grasp heavily", advance: {hold_steps: 40}}
      - {visual: "put the dropper back to the red cup", tactile: "grasp lightly"}
