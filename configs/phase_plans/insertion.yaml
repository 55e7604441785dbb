# ViTaL phase plans for the insertion task (paper App. A.2): one phase.
task: insertion
plans:
  - instruction: "the robot inserts the purple peg into the top left corner of the tabletop"
    phases:
      - {visual: "the robot inserts the purple peg into the top left corner of the tabletop", tactile: "insert the peg"}
  - instruction: "the robot inserts the purple peg into the top right corner of the tabletop"
    phases:
      - {visual: "the robot inserts the purple peg into the top right corner of the tabletop", tactile: "insert the peg"}
