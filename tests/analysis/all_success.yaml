# Two conditions in which the scripted participants reach the goal: with its failed trials left out of
# the export, the all-success pilot of issue 15.
slug: all-success
title: Every trial succeeds
conditions: [ioda, always-project]
policy_variant: return-first
user_axes: [x]
familiarisation: {rollouts: 10, seed: 7}
predictions:
  - {start: [1.3, -0.3], goal: [0.0, 0.7], user_command: {x: 0.0}, steps_ahead: 10}
teleop:
  time_limit_s: 30
  countdown_s: 0
  trials:
    - {start: [-0.4, -0.8], subgoals: [[-1.35, 0.4]], goal: [0.2, 0.8]}
    - {start: [0.5, -0.8], subgoals: [[1.35, 0.3]], goal: [-0.2, 0.8]}
questionnaires:
  after_block:
    - {kind: likert, id: predictable, prompt: "The robot moved the way I expected it to.", points: 7}
analysis:
  primary: success_rate
  contrasts:
    - {measure: success_rate, a: ioda, b: always-project, test: wilcoxon}
consent: You agree to take part.
instructions: {familiarisation: Watch., prediction: Guess., teleop: Steer.}
completion: {code: ALLWIN}
