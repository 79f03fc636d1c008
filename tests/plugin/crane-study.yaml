# A study of the tests' own crane task (tests/plugin/crane_task.py): the participant lowers the hook over the drop
# point while the policy drives the trolley to its goal.
slug: crane-study
title: Crane
task: crane
conditions: [naive, ioda]
policy_variant: crane-plain
familiarisation: {rollouts: 3, min_steps: 1}
predictions:
  - {start: [0.0, -0.5, 1.0], goal: [0.0, 0.5], user_command: {hook: -1.0}, steps_ahead: 5}
teleop:
  time_limit_s: 3
  countdown_s: 0
  trials:
    - {start: [-0.5, -0.5], subgoals: [[0.0, 0.0]], goal: [0.5, 0.5]}
    - {start: [0.5, -0.5], subgoals: [[0.2, 0.0]], goal: [-0.3, 0.5]}
questionnaires:
  after_block:
    - {kind: likert, id: predictable, prompt: The crane did what I expected., points: 7}
analysis:
  primary: prediction_error
  contrasts:
    - {measure: prediction_error, a: ioda, b: naive, expect: lower}
    - {measure: hook_down_share, a: ioda, b: naive}
consent: You agree.
instructions: {familiarisation: Watch., prediction: Guess., teleop: Lower the hook over the drop point.}
completion: {code: CRANE1}
