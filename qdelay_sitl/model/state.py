"""Layout of the 13-element rigid-body state vector shared by plant, controller and wire format.

``x = [p_enu (3, m), v_enu (3, m/s), q_wxyz (4, unit quaternion body FLU -> world ENU), w_flu (3, rad/s)]``
"""

STATE_DIM = 13
P0, P1 = 0, 3  # position, ENU world frame [m]
V0, V1 = 3, 6  # velocity, ENU world frame [m/s]
Q0, Q1 = 6, 10  # attitude quaternion (w, x, y, z), rotates FLU body vectors into ENU world
W0, W1 = 10, 13  # body angular rate, FLU body frame [rad/s]
