"""Ego vehicle parameters (the Chrysler Pacifica NAVSIM uses), docs/scoring.md section 1."""

EGO_WIDTH = 2.297
EGO_FRONT = 4.049  #: rear axle to front bumper
EGO_REAR = 1.127  #: rear axle to rear bumper
EGO_LENGTH = EGO_FRONT + EGO_REAR  #: 5.176
EGO_WHEELBASE = 3.089
