# A second, deeper digging pass for the variant study (bench/bench_variants.py): 14 s, the
# bucket goes ~0.3 m deeper than excavation.yaml and drags further. Format: excavation.yaml.
name: excavation_deep
description: >-
  Deeper digging pass: start, hold, penetrate, drag, curl, lift, hold; theta -90 to -155 deg.
type: waypoints
theta_unit: deg
waypoints:
  - {t: 0.0, x: 2.20, y: -0.30, theta: -90.0}    # start (as excavation.yaml)
  - {t: 1.0, x: 2.20, y: -0.30, theta: -90.0}    # hold
  - {t: 4.0, x: 2.00, y: -1.00, theta: -100.0}   # penetrate, deeper
  - {t: 7.0, x: 1.50, y: -1.10, theta: -115.0}   # drag, longer
  - {t: 9.5, x: 1.30, y: -0.85, theta: -145.0}   # curl
  - {t: 12.0, x: 1.40, y: -0.30, theta: -155.0}  # lift
  - {t: 14.0, x: 1.40, y: -0.30, theta: -155.0}  # hold
