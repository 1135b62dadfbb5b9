pub mod pb;
pub mod service;
