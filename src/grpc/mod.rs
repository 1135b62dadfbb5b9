pub mod pb;
pub mod experiment;
pub mod service;
