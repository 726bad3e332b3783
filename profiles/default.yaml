# pcle default profile: the built-in defaults, stated here so they can be read and copied.
# Every key is optional; anything not given takes the built-in default (see `pcle profile show`).
# Units are in the key names. Paper values are cited by section (DESIGN §4).
seed: 0
loop:
  physics_hz: 600      # LCM of 200 Hz control and 60 Hz imaging (DESIGN §1)
  control_hz: 200      # mid-level optimizer rate (paper §IV)
  imaging_hz: 60       # pCLE frame rate (paper §IV)
focus:
  thresholds:
    t1: 0.10           # out of range (paper §II)
    t2: 0.47           # in focus (paper §II)
  direction_rule: gradient   # DESIGN §5.1; `paper-literal` keeps the printed rule
teleop:
  beta: 0.015          # 15 um/s per 1 mm/s (paper §IV)
  k_p_n_per_m: 50.0    # haptic elasticity (paper §IV)
  b_n_s_per_m: 5.0     # haptic damping (paper §IV)
  mtm_step_hz: null    # the virtual MTM's own PyBullet client: null steps it once per control period (assumption; docs/decisions.md)
