//! cell-world-sim: the robot stand-in, the operator, the flank and its screws, contacts
