//! cell-supervisor: the mode state machine of the paper's Fig. 2
