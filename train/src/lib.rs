//! Training of the MM-DSQN family (DQN) with tch/libtorch; exports to the runtime's model format.
