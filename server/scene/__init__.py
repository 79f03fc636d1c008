"""The participant's 3-D scene: the viser server, one scene per participant, and its proxy."""
