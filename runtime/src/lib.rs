#![doc = include_str!("../README.md")]

pub mod driver_task;
pub mod hal_backend;
pub mod ipc;
pub mod periodic;
pub mod record;
pub mod replay;
pub mod rt;
pub mod stats;
pub mod supervisor;
