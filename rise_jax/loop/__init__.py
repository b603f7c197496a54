"""The closed loop's parts: sensors, estimators, actuators (rotors, allocation) and the plant."""
