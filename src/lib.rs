#![doc = include_str!("../README.md")]

pub mod busload;
pub mod cell;
pub mod cobot_master;
pub mod config;
pub mod demo;
pub mod ipc_arm;
pub mod measure;
pub mod probe;
pub mod replay;
pub mod selftest;
pub mod teleauto;
pub mod teleauto_ipc;
pub mod telecollab;
