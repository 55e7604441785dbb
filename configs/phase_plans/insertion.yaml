# ViTaL phase plans for the insertion task (paper App. A.2): one phase.
task: insertion
plans:
  - instruction: "insert the peg into the top left hole"
    phases:
      - {visual: "the robot inserts the purple peg into the top left corner of the tabletop", tactile: "insert the peg"}
  - instruction: "insert the peg into the top right hole"
    phases:
      - {visual: "the robot inserts the purple peg into the top right corner of the tabletop", tactile: "insert the peg"}
