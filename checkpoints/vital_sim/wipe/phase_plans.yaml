# ViTaL phase plans for the wiping task (paper App. A.1): one phase.
task: wipe
plans:
  - instruction: "wipe the orange marks"
    phases:
      - {visual: "wipe the orange marks", tactile: "wipe the board"}
  - instruction: "wipe the black marks"
    phases:
      - {visual: "wipe the black marks", tactile: "wipe the board"}
