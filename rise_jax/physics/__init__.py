"""Kinematics, the equations of motion, the CoM-decoupled form of eq. (3)-(5), small fast solves."""
