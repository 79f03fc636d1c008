# The multi-instance test's study (tests/deploy): three conditions, so the balanced Latin square has
# six rows and 40 arrivals cannot split evenly; one short teleop trial per condition.
slug: deploy-test
title: Deployment test
description: Two app instances behind nginx; not for participants.
conditions: [ioda, naive, always-project]
policy_variant: return-first
user_axes: [x]
control_rate_hz: 20
familiarisation: {rollouts: 1, seed: 3, playback_speed: 10.0, show_trails: false}
teleop:
  time_limit_s: 1.5
  countdown_s: 0
  trials:
    - {start: [-0.4, -0.8], subgoals: [[-1.8, 1.6]], goal: [0.2, 0.8]}
consent: Deployment test.
instructions: {familiarisation: Watch., prediction: Predict., teleop: Steer.}
completion: {code: DEPLOYTEST}
