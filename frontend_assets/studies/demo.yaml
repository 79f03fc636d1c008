# Demo study: the 2-D goal navigation task of the IODA paper (Figure 1).
# The participant steers the robot left and right (x); the robot's own policy moves it up and down (y).
# Coordinates are metres on the plane: the grey workspace is [-1, 1]^2, the arena [-2, 2]^2.
slug: steering-demo
title: Steering a robot together
description: >-
  Within-subjects demo of partitioned control. The participant controls x and the policy controls y,
  under three conditions in a balanced Latin-square order.

# always-project projects every state the policy sees onto the history D, in or out of distribution.
conditions: [naive, ioda, always-project]
policy_variant: return-first
user_axes: [x]
control_rate_hz: 20

# 0.4 m/s at full command, on both axes (the policies were trained at 1 m/s): a pace people can follow.
# `ioda feasibility --study steering-demo` checks it: a participant on the keyboard with a 300 ms (and a
# 500 ms) reaction reaches every checkpoint and then the goal under IODA; naive return-first stalls outside.
pace:
  robot_speed: 0.4

# The words every page, the panel and the scene use; the instructions below use the same ones.
vocabulary:
  subgoal: checkpoint
  goal: goal

# playback_speed is relative to the study's pace: 1.0 shows the robot as fast as it moves when steered.
familiarisation:
  rollouts: 20
  seed: 3
  playback_speed: 1.0
  show_trails: true

# Every trial is repeated once per condition ("each", the default), in the participant's order.
# user_command is what the participant is told their control does: -1 full left, 0 still, 1 full right.
# steps_ahead at 20 Hz and 0.4 m/s: 25 steps are 1.25 s, up to 0.5 m.
predictions:
  - {start: [0.0, -0.6], goal: [0.0, 0.7], user_command: {x: 0.0}, steps_ahead: 25}
  - {start: [0.5, -0.5], goal: [-0.3, 0.6], user_command: {x: 1.0}, steps_ahead: 35}
  - {start: [1.3, -0.3], goal: [0.0, 0.7], user_command: {x: 0.0}, steps_ahead: 25}
  - {start: [-1.4, 0.0], goal: [0.4, 0.5], user_command: {x: 0.0}, steps_ahead: 25}
  - {start: [-1.2, -0.5], goal: [0.0, 0.8], user_command: {x: -0.5}, steps_ahead: 25}
  - {start: [1.5, 0.4], goal: [-0.5, 0.5], user_command: {x: 1.0}, steps_ahead: 20, show_outcome: false}

# Figure 1 layouts: start low, one subgoal outside the workspace, goal high. Each subgoal is far
# enough above the start (|sy - y0| >= |sx - x0| + 0.2) that the participant's x can get there
# before the policy's y passes it; otherwise the layout fails in every condition.
teleop:
  time_limit_s: 30
  countdown_s: 3
  # A free try of the controls before Robot A, inside the grey square (logged as practice, not analysed).
  practice: {start: [0.0, -0.8], subgoals: [[0.6, 0.0]], goal: [-0.4, 0.7], time_limit_s: 15}
  trials:
    - {start: [-0.4, -0.8], subgoals: [[-1.35, 0.4]], goal: [0.2, 0.8]}
    - {start: [0.5, -0.8], subgoals: [[1.35, 0.3]], goal: [-0.2, 0.8]}
    - {start: [-0.6, -0.8], subgoals: [[-1.35, 0.2]], goal: [0.4, 0.8]}

questionnaires:
  after_block:
    - kind: likert
      id: predictable
      prompt: The robot moved the way I expected it to.
      points: 7
      low: Strongly disagree
      high: Strongly agree
    - kind: likert
      id: easy
      prompt: It was easy to reach the checkpoints and the goal with this robot.
      points: 7
      low: Strongly disagree
      high: Strongly agree
    - kind: nasa_tlx
      id: tlx
  final:
    - kind: likert
      id: overall_natural
      prompt: Sharing control with a robot that moves on its own felt natural.
      points: 7
      low: Strongly disagree
      high: Strongly agree
    - kind: text
      id: differences
      prompt: Did the robots behave differently? If so, how? Anything else you would like to tell us?
      max_length: 2000

# The hypotheses, declared before the data: `ioda analyze` tests these first (Holm within the primary
# outcome's contrasts; the others only once every primary one holds) and labels the rest exploratory.
analysis:
  primary: prediction_error          # alignment: the paper's expectation measure d(W(s), actual)
  alpha: 0.05
  test: paired_t                     # on the participant × condition means, with d_z
  contrasts:
    - {measure: prediction_error, a: ioda, b: naive, expect: lower, claim: alignment}
    - {measure: prediction_error, a: ioda, b: always-project, expect: lower, claim: alignment}
    # success per participant and condition takes 4 values (0 to 3 of 3 trials): a rank test
    - {measure: success_rate, a: ioda, b: naive, expect: higher, claim: performance, test: wilcoxon}
    - {measure: success_rate, a: ioda, b: always-project, expect: higher, claim: performance, test: wilcoxon}
  correlations:
    - {x: prediction_error, y: success_rate, claim: correlation}
  composites:
    - {id: ease, items: [predictable, easy], label: "predictable and easy to steer"}

consent: |
  ## Welcome, and thank you for your interest

  This study is run by a robotics research group. It takes about **20 minutes**.

  **What you will do.** You will watch a small robot move on a flat surface, guess where it will
  go, and then help it reach some checkpoints and goals by steering it left and right with your mouse or
  keyboard while the robot moves up and down by itself. Afterwards you answer a few short questions.

  **What we record.** Your mouse and keyboard input during the tasks, where the robot went, your
  guesses and your answers. We do not record your name, your camera or your microphone. The data
  are stored under a random code and used only for research.

  **Your rights.** Taking part is voluntary. You can stop at any time by closing the page, without
  giving a reason. If you want your data removed later, contact the researchers with your code.

  By clicking **I agree** you confirm that you are 18 or older, have read this page, and agree to take part.

instructions:
  familiarisation: |
    ## Getting to know the robot

    The grey square is the robot's usual working area. The robot will drive to its goal on its
    own, **twenty times** (about a minute). Just watch: you do not need to do anything.
    Try to get a feeling for how it moves; you will need it later.
  prediction: |
    ## Guess where the robot goes

    The robot will stand still somewhere, sometimes outside the grey square. We tell you how you
    are steering it left or right. **Click where you think the robot will be a moment later.**
    There are no wrong answers: we want your best guess. Sometimes we then show you where it really went.
  teleop: |
    ## Steer the robot together

    Now you work as a team. **You** move the robot left and right with the slider, the on-screen
    buttons or the **J** and **L** keys. **The robot** moves up and down by itself.

    Reach the blue **checkpoint** first (it lies outside the grey square), then the orange **goal**.
    Each try has a time limit, shown on screen. First comes a short practice try to get a feel for
    the controls; it does not count. Then you will work with several robots, named Robot A,
    Robot B and so on; after each robot we ask a few questions about it.

completion:
  code: IODADEMO
  # Prolific style instead (exactly one of the two):
  # redirect_url: https://app.prolific.com/submissions/complete?cc=IODADEMO
