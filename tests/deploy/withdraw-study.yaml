# The cross-instance withdrawal test's study (tests/deploy): one quick rollout, then a long teleop trial.
slug: withdraw-test
title: Withdrawal test
description: Two app instances on one database; not for participants.
conditions: [ioda]
policy_variant: return-first
user_axes: [x]
control_rate_hz: 20
familiarisation: {rollouts: 1, seed: 3, playback_speed: 10.0, show_trails: false}
teleop:
  time_limit_s: 60
  countdown_s: 0
  trials:
    - {start: [-0.4, -0.8], subgoals: [[-1.8, 1.6]], goal: [0.2, 0.8]}
consent: Withdrawal test.
instructions: {familiarisation: Watch., prediction: Predict., teleop: Steer.}
completion: {code: WITHDRAWTEST}
