pub mod codec;
pub mod connections;
pub mod experiment;
pub mod pb;
pub mod service;
pub mod subscriber;
