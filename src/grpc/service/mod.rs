//! The six services, one file each, over one `Api`: conversion in (`convert`,
//! `auth`), one call into `daemon::Core`, conversion out. Only the grpc layer knows
//! prost types; `From<CoreError> for Status` (in `convert`) decides codes.

mod calibration;
mod experiment;
mod lab;
mod pose;
pub(crate) mod position;
pub(crate) mod system;
pub(crate) mod table;

pub use pose::ArmApi;
pub(crate) use system::system_status;

use crate::daemon::Core;
use std::pin::Pin;
use std::sync::Arc;
use tokio_stream::Stream;
use tonic::Status;

pub(crate) type BoxStream<T> = Pin<Box<dyn Stream<Item = Result<T, Status>> + Send>>;

/// The API over the core, and the server's connections (for GetStatus).
#[derive(Clone)]
pub struct Api(
    pub Arc<Core>,
    pub(crate) Arc<crate::grpc::connections::Connections>,
);
