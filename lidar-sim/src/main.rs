//! lidar-sim process (wiring added by its issue).
fn main() {}
