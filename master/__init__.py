"""The PC104 master program: drivers, the 20 ms cycle, EKF, fuzzy control, avoidance.

Only the port names change between the emulated rig and real boards.
"""
