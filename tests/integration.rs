//! The integration tests: each module runs the real robotcell binaries (`cell_integration`'s
//! helpers start them in their own iceoryx2 root and prefix). The tier each module belongs to
//! is listed in docs/src/development/tests.md.

mod accuracy;
mod bad_skeleton;
mod blackbox;
mod bridge;
mod bridge_remote_kinect;
mod bridge_remote_recorder;
mod calibration;
mod camera_opencv;
mod chaos;
mod chaos_realtime;
mod check_config;
mod dead_input;
mod docs;
mod experiment;
mod fault_camera;
mod fault_robot_side;
mod help_examples;
mod ipc_frames;
mod kinect_udp;
mod launcher;
mod loaded_machine;
mod logs;
mod recorder;
mod replay_modes;
mod safety_paths;
mod screw_vision;
mod sim_time;
mod stuck_camera;
mod systemd_container;
mod systemd_units;
mod top;
mod world_sim;
