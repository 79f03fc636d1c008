# A short study for the scene-driven server tests (tests/server/test_scene_phases.py): every phase, quickly.
# The checkpoint lies far outside the workspace, so the teleop trials end by their time limit.
slug: scene-phases
title: Scene phases
conditions: [naive, ioda]
policy_variant: return-first
user_axes: [x]
control_rate_hz: 20
pace:
  robot_speed: 0.4
familiarisation:
  rollouts: 2
  seed: 5
  playback_speed: 4.0
predictions:
  - {start: [0.0, -0.6], goal: [0.0, 0.7], user_command: {x: 0.0}, steps_ahead: 10, condition: naive}
  - {start: [0.5, -0.5], goal: [-0.3, 0.6], user_command: {x: 1.0}, steps_ahead: 10, condition: ioda, show_outcome: false}
teleop:
  time_limit_s: 4
  countdown_s: 1
  practice: {start: [0.0, -0.8], goal: [0.0, 0.7], time_limit_s: 2}
  trials:
    - {start: [0.3, -0.8], subgoals: [[-1.8, 1.6]], goal: [-0.8, 0.8]}
questionnaires:
  after_block:
    - {kind: likert, id: predictable, prompt: The robot moved the way I expected it to., points: 5}
consent: You agree to take part.
instructions: {familiarisation: Watch., prediction: Guess., teleop: Steer.}
completion: {code: PHASES-OK}
