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

familiarisation:
  rollouts: 10
  seed: 7
  playback_speed: 0.5
  show_trails: true

# Every trial is repeated once per condition ("each", the default), in the participant's order.
# user_command is what the participant is told their control does: -1 full left, 0 still, 1 full right.
predictions:
  - {start: [0.0, -0.6], goal: [0.0, 0.7], user_command: {x: 0.0}, steps_ahead: 10}
  - {start: [0.5, -0.5], goal: [-0.3, 0.6], user_command: {x: 1.0}, steps_ahead: 15}
  - {start: [1.3, -0.3], goal: [0.0, 0.7], user_command: {x: 0.0}, steps_ahead: 10}
  - {start: [-1.4, 0.0], goal: [0.4, 0.5], user_command: {x: 0.0}, steps_ahead: 10}
  - {start: [-1.2, -0.5], goal: [0.0, 0.8], user_command: {x: -0.5}, steps_ahead: 10}
  - {start: [1.5, 0.4], goal: [-0.5, 0.5], user_command: {x: 1.0}, steps_ahead: 8, show_outcome: false}

# Figure 1 layouts: start low, one subgoal outside the workspace, goal high. Each subgoal is far
# enough above the start (|sy - y0| >= |sx - x0| + 0.2) that the participant's x can get there
# before the policy's y passes it; otherwise the layout fails in every condition.
teleop:
  time_limit_s: 30
  countdown_s: 3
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
      prompt: It was easy to reach the targets with this robot.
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

consent: |
  ## Welcome, and thank you for your interest

  This study is run by a robotics research group. It takes about **20 minutes**.

  **What you will do.** You will watch a small robot move on a flat surface, guess where it will
  go, and then help it reach some targets by steering it left and right with your mouse or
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

    The grey square is the robot's usual working area. The robot will drive to its target on its
    own, **ten times**. Just watch: you do not need to do anything.
    Try to get a feeling for how it moves; you will need it later.
  prediction: |
    ## Guess where the robot goes

    The robot will stand still somewhere, sometimes outside the grey square. We tell you how you
    are steering it left or right. **Click where you think the robot will be a moment later.**
    There are no wrong answers: we want your best guess. Sometimes we then show you where it really went.
  teleop: |
    ## Steer the robot together

    Now you work as a team. **You** move the robot left and right with the slider, the on-screen
    buttons or the keys shown on screen. **The robot** moves up and down by itself.

    Reach the **checkpoint** first (it lies outside the grey square), then the **target**.
    Each try has a time limit, shown on screen. You will work with several robots, named
    Robot A, Robot B and so on; after each robot we ask a few questions about it.

completion:
  code: IODADEMO
  # Prolific style instead (exactly one of the two):
  # redirect_url: https://app.prolific.com/submissions/complete?cc=IODADEMO
