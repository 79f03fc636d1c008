# The second planned study, the paper's motivating example: a robot arm carries a watering can across a table
# and the participant tilts the can to water the flower pots on the way. The policy drives the arm (x and y); the
# participant owns the tilt. Coordinates are metres on the table from the arm's base: the arm's hand moves within
# x 0.40-0.65, y -0.35-0.35; the spout, where the water falls, is 0.12 m nearer the base (x 0.28-0.53).
# `scripts/run.sh` serves it beside the demo study (http://127.0.0.1:8000/join/watering-demo); `ioda simulate-study
# --study watering` runs it headless and `ioda analyze --study watering` analyses it.
slug: watering-demo
title: Watering plants with a robot arm
description: >-
  Within-subjects study of partitioned control on the plant-watering task. The participant tilts the can and the
  spill-stop policy carries it, under three conditions in a balanced Latin-square order.

task: plant-watering
conditions: [naive, ioda, always-project]
policy_variant: spill-stop
user_axes: [tilt]
control_rate_hz: 20

# 0.1 m/s at full command (the policies were trained at 0.25 m/s): the tilt and the flow slow down alike, so a pot
# needs as long a pour as at the trained pace, in 2.5 times the ticks. At this pace a person who reacts in 300 ms
# and tilts with the keys waters every pot while the arm carries the can on (`ioda feasibility --study watering`).
pace:
  robot_speed: 0.1

vocabulary:
  subgoal: flower pot
  subgoals: flower pots
  goal: resting spot

familiarisation:
  rollouts: 20
  seed: 0
  playback_speed: 1.0
  show_trails: true

# A start may hold a tilted can: [x, y, tilt in radians]. The participant's command is the tilt rate: 1 tilts the
# can further at full speed, 0 holds it, -1 rights it.
predictions:
  - {start: [0.5, -0.25], goal: [0.5, 0.25], user_command: {tilt: 0.0}, steps_ahead: 30}
  - {start: [0.5, -0.25, 0.8], goal: [0.5, 0.25], user_command: {tilt: 0.0}, steps_ahead: 30}
  - {start: [0.6, 0.2, 0.6], goal: [0.45, -0.25], user_command: {tilt: 1.0}, steps_ahead: 30}
  - {start: [0.45, 0.0, 0.9], goal: [0.6, 0.3], user_command: {tilt: -1.0}, steps_ahead: 30, show_outcome: false}

# Two flower pots on the spout's way from the start to the resting spot; a pot is [x, y] (it needs the task's
# 0.2 L) or [x, y, litres]. These need 0.1-0.12 L: about a second of pouring as the spout passes over.
teleop:
  time_limit_s: 30
  countdown_s: 3
  practice: {start: [0.55, -0.25], subgoals: [[0.43, 0.0, 0.1]], goal: [0.55, 0.25], time_limit_s: 15}
  trials:
    - {start: [0.5, -0.3], subgoals: [[0.38, -0.08, 0.1], [0.38, 0.14, 0.1]], goal: [0.5, 0.3]}
    - {start: [0.6, 0.3], subgoals: [[0.47, 0.1, 0.1], [0.45, -0.12, 0.1]], goal: [0.55, -0.3]}
    - {start: [0.45, -0.28], subgoals: [[0.35, -0.06, 0.1], [0.39, 0.16, 0.12]], goal: [0.55, 0.3]}

questionnaires:
  after_block:
    - kind: likert
      id: predictable
      prompt: The arm moved the way I expected it to.
      points: 7
    - kind: likert
      id: easy
      prompt: It was easy to water the flower pots with this robot.
      points: 7
    - kind: nasa_tlx
      id: tlx
  final:
    - kind: text
      id: differences
      prompt: Did the robots behave differently? If so, how?
      max_length: 2000

analysis:
  primary: prediction_error
  alpha: 0.05
  test: paired_t
  contrasts:
    - {measure: prediction_error, a: ioda, b: naive, expect: lower, claim: alignment}
    - {measure: prediction_error, a: ioda, b: always-project, expect: lower, claim: alignment}
    - {measure: success_rate, a: ioda, b: naive, expect: higher, claim: performance, test: wilcoxon}
    - {measure: water_per_pot_l, a: ioda, b: naive, expect: higher, claim: performance}
  correlations:
    - {x: prediction_error, y: success_rate, claim: correlation}
  composites:
    - {id: ease, items: [predictable, easy], label: "predictable and easy to water with"}

consent: |
  ## Welcome, and thank you for your interest

  This study is run by a robotics research group. It takes about **20 minutes**.

  **What you will do.** You will watch a robot arm carry a watering can across a table, guess where it will go,
  and then water some flower pots by tilting the can while the arm carries it. Afterwards you answer a few
  short questions.

  **What we record.** Your input during the tasks, where the arm went, your guesses and your answers. We do not
  record your name, your camera or your microphone. The data are stored under a random code and used only for
  research.

  **Your rights.** Taking part is voluntary. You can stop at any time by closing the page, without giving a
  reason. If you want your data removed later, contact the researchers with your code.

  By clicking **I agree** you confirm that you are 18 or older, have read this page, and agree to take part.

instructions:
  familiarisation: |
    ## Getting to know the robot

    The robot arm will carry its watering can to a resting spot on its own, **twenty times**. Just watch: you
    do not need to do anything. Try to get a feeling for how it moves; you will need it later.
  prediction: |
    ## Guess where the arm goes

    The arm holds still somewhere, sometimes with the can tilted. We tell you how you are tilting the can.
    **Click where you think the arm will be a moment later.** There are no wrong answers.
  teleop: |
    ## Water the plants together

    Now you work as a team. **You** tilt the can: tilt it to pour, and set it upright to stop. **The robot**
    carries the can to its resting spot by itself.

    Water each **flower pot** on the way (each needs a little water), then let the arm reach its **resting
    spot**. Water that misses the pots is spilled. Each try has a time limit. First comes a short practice try;
    it does not count. Then you will work with several robots, named Robot A, Robot B and so on; after each
    robot we ask a few questions about it.

completion:
  code: IODAWATER
