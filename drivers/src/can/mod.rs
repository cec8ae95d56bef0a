//! CAN transports. The frame types, the [`CanBus`] trait and the
//! in-process [`VirtualBus`] live in the `hotcell-can` crate (shared with
//! the emulated devices in `hotcell-sim`) and are re-exported here;
//! the SocketCAN and slcan transports are here, with their tokio side
//! ([`tokio_io`]) for the tools that listen.

pub mod slcan;
pub use slcan::{Slcan, SlcanConfig, SlcanError, SlcanPort};
pub mod socketcan;
pub use socketcan::{AcceptanceFilter, SocketCan, SocketCanError};
pub mod tokio_io;
pub use tokio_io::{
    AsyncCan, AsyncCanError, AsyncTransport, PortFd, ReactorFd, SendStep, TokioSlcan,
    TokioSocketCan,
};
pub mod bridge;
pub use bridge::{Bridge, BridgeError, BridgeStats};

pub use hotcell_can::{
    BusError, BusState, CanBus, CanFrame, CanId, DataFrame, ErrorFrame, ExtendedId, FrameError,
    ReceivedFrame, RemoteFrame, StandardId, VirtualBus, VirtualBusConfig, VirtualBusError,
    VirtualEndpoint, timing,
};
