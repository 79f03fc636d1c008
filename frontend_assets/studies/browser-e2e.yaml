# Small study for the browser end-to-end test (tests/e2e): every phase once or twice, kept short.
# The subgoal lies far outside the workspace, so a teleop trial only ends by its time limit: the test
# has the whole trial for reloading, taking over and measuring latency.
slug: browser-e2e
title: Browser end-to-end study
description: A short study that the headless-Chromium test walks through; not for participants.
conditions: [naive, ioda]
policy_variant: return-first
user_axes: [x]
control_rate_hz: 20

familiarisation:
  rollouts: 2
  seed: 11
  playback_speed: 4.0
  show_trails: true

predictions:
  - {start: [0.0, -0.6], goal: [0.0, 0.7], user_command: {x: 0.0}, steps_ahead: 10, condition: naive}
  - {start: [0.5, -0.5], goal: [-0.3, 0.6], user_command: {x: 1.0}, steps_ahead: 10, condition: ioda, show_outcome: false}

teleop:
  time_limit_s: 20
  countdown_s: 1
  trials:
    - {start: [0.3, -0.8], subgoals: [[-1.8, 1.6]], goal: [-0.8, 0.8]}

questionnaires:
  after_block:
    - kind: likert
      id: predictable
      prompt: The robot moved the way I expected it to.
      points: 5
      low: Strongly disagree
      high: Strongly agree
    - kind: nasa_tlx
      id: tlx
  final:
    - kind: text
      id: comments
      prompt: Anything else you would like to tell us?
      max_length: 500

consent: |
  ## Browser test

  This is the consent page of the browser end-to-end test. By clicking **I agree** you take part.

instructions:
  familiarisation: |
    ## Watch

    The robot drives to its goal on its own, **twice**. Just watch.
  prediction: |
    ## Guess

    **Click where you think the robot will be a moment later.**
  teleop: |
    ## Steer

    Steer left and right with the slider, the buttons or the **J** / **L** keys.

completion:
  code: E2E-DONE-42
