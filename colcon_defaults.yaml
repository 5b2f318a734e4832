# colcon reads ./colcon_defaults.yaml from the directory it runs in.
# colcon's crawler stops at the first package it finds (the root package.xml), so it never sees
# the nested src/excavator_msgs on its own. These base paths add it:
#  - run colcon in this repo's root: "." finds excavator_osc, "src/excavator_msg*" excavator_msgs;
#  - in a workspace ws/ with this repo in ws/src/<any name>/: link or copy this file to
#    ws/colcon_defaults.yaml ("src/*/src/excavator_msg*" finds it), or instead link the package:
#    ln -s <repo>/src/excavator_msgs ws/src/excavator_msgs (then plain colcon works unchanged).
# Patterns that match nothing are dropped by colcon.
list:
  base-paths: [".", "src/excavator_msg*", "src/*/src/excavator_msg*"]
info:
  base-paths: [".", "src/excavator_msg*", "src/*/src/excavator_msg*"]
graph:
  base-paths: [".", "src/excavator_msg*", "src/*/src/excavator_msg*"]
build:
  base-paths: [".", "src/excavator_msg*", "src/*/src/excavator_msg*"]
test:
  base-paths: [".", "src/excavator_msg*", "src/*/src/excavator_msg*"]
