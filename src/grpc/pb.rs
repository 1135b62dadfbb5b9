//! Generated protobuf and gRPC types (package `iar.v1`). Only `grpc` uses them.
#![allow(clippy::all, missing_docs)]

tonic::include_proto!("iar.v1");

/// The encoded descriptor set, for server reflection.
pub const FILE_DESCRIPTOR_SET: &[u8] = tonic::include_file_descriptor_set!("iar_descriptor");
