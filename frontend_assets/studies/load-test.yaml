# Load-test study for `ioda bench-platform`: participants go straight to long teleop trials.
slug: load-test
title: Load test
description: Benchmark study; not for participants.
conditions: [ioda, naive]
policy_variant: return-first
user_axes: [x]
control_rate_hz: 20
familiarisation: {rollouts: 1, seed: 3, playback_speed: 4.0, show_trails: false}
teleop:
  time_limit_s: 60
  countdown_s: 0
  trials:
    - {start: [-0.4, -0.8], subgoals: [[-1.35, 0.4]], goal: [0.2, 0.8]}
    - {start: [0.5, -0.8], subgoals: [[1.35, 0.3]], goal: [-0.2, 0.8]}
consent: Load test.
instructions: {familiarisation: Watch., prediction: Predict., teleop: Steer.}
completion: {code: LOADTEST}
