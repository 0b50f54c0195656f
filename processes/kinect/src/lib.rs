//! cell-kinect: kinect/skeleton from the sim source or a UDP skeleton bridge
