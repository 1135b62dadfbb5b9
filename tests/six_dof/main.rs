//! Issue 23, six degrees of freedom: one test binary for the area (`cargo test --test
//! six_dof`). Each file drives its part through the library's public interface, with
//! expectations from closed forms, published figures or independent computations.

mod arm;
mod imu;
mod iso;
mod lab;
mod live;
mod nav;
