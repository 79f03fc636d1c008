# Load-test study of the watering task for `ioda bench-platform --study watering`: participants go straight to long
# teleop trials of the arm carrying the can, each frame posing the arm, the can, the stream and the pots' water.
slug: load-test-watering
title: Load test (watering)
description: Benchmark study; not for participants.
task: plant-watering
conditions: [ioda, naive]
policy_variant: spill-stop
user_axes: [tilt]
control_rate_hz: 20
pace: {robot_speed: 0.1}
familiarisation: {rollouts: 1, seed: 0, playback_speed: 4.0, show_trails: false}
teleop:
  time_limit_s: 60
  countdown_s: 0
  trials:
    - {start: [0.5, -0.3], subgoals: [[0.38, -0.08, 0.3], [0.38, 0.14, 0.3]], goal: [0.5, 0.3]}
    - {start: [0.6, 0.3], subgoals: [[0.47, 0.1, 0.3], [0.45, -0.12, 0.3]], goal: [0.55, -0.3]}
consent: Load test.
instructions: {familiarisation: Watch., prediction: Predict., teleop: Tilt.}
completion: {code: LOADTEST}
