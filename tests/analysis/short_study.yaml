# A short version of the demo study for the analysis tests: the same task, conditions and policy,
# fewer rollouts, predictions and layouts, and a 10 s time limit (the naive trials run to it).
slug: short-steering
title: Steering a robot together (short)
conditions: [naive, ioda, always-project]
policy_variant: return-first
user_axes: [x]
control_rate_hz: 20
familiarisation: {rollouts: 6, seed: 7}
predictions:
  - {start: [1.3, -0.3], goal: [0.0, 0.7], user_command: {x: 0.0}, steps_ahead: 10}
  - {start: [-1.2, -0.5], goal: [0.0, 0.8], user_command: {x: -0.5}, steps_ahead: 10}
teleop:
  time_limit_s: 10
  countdown_s: 0
  trials:
    - {start: [-0.4, -0.8], subgoals: [[-1.35, 0.4]], goal: [0.2, 0.8]}
    - {start: [0.5, -0.8], subgoals: [[1.35, 0.3]], goal: [-0.2, 0.8]}
questionnaires:
  after_block:
    - {kind: likert, id: predictable, prompt: "The robot moved the way I expected it to.", points: 7}
    - {kind: likert, id: confusing, prompt: "The robot's moves confused me.", points: 7, reverse: true}
    - {kind: nasa_tlx, id: tlx}
  final:
    - {kind: likert, id: natural, prompt: "Sharing control felt natural.", points: 5}
    - {kind: text, id: comments, prompt: "Anything else?", max_length: 500}
analysis:
  primary: prediction_error
  contrasts:
    - {measure: prediction_error, a: ioda, b: naive, expect: lower, claim: alignment}
    - {measure: prediction_error, a: ioda, b: always-project, expect: lower, claim: alignment}
    - {measure: success_rate, a: ioda, b: naive, expect: higher, claim: performance, test: wilcoxon}
  correlations:
    - {x: prediction_error, y: success_rate}
  composites:
    - {id: clarity, items: [predictable, confusing]}
consent: You agree to take part.
instructions: {familiarisation: Watch., prediction: Guess., teleop: Steer.}
completion: {code: SHORT1}
