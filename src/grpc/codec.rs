//! The gRPC codec of every `iar.v1` service: prost's, except that a request the
//! server cannot decode is the caller's fault — INVALID_ARGUMENT naming the message
//! type and what was wrong — where tonic's `ProstCodec` answers INTERNAL. Wired by
//! `build.rs` (`codec_path`). The generated clients use the same codec; a *response*
//! that does not decode stays INTERNAL (the request types are known from the proto:
//! `REQUEST_TYPES`, written by `build.rs`). Framing errors (a frame's length past
//! the end of the body, a bad compression flag, no message at all) are found before
//! any codec runs, by [`checked_request`]'s body check, a layer under every service.

use std::marker::PhantomData;
use tonic::Status;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic_prost::{ProstCodec, ProstDecoder, ProstEncoder};

include!(concat!(env!("OUT_DIR"), "/iar_request_types.rs"));

/// prost's codec with the request decode errors INVALID_ARGUMENT.
#[derive(Debug, Clone)]
pub struct IarCodec<T, U> {
    _pd: PhantomData<(T, U)>,
}

impl<T, U> Default for IarCodec<T, U> {
    fn default() -> Self {
        Self { _pd: PhantomData }
    }
}

impl<T, U> Codec for IarCodec<T, U>
where
    T: prost::Message + Send + 'static,
    U: prost::Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = IarDecoder<U>;

    fn encoder(&mut self) -> Self::Encoder {
        ProstCodec::<T, U>::raw_encoder(BufferSettings::default())
    }

    fn decoder(&mut self) -> Self::Decoder {
        IarDecoder(ProstCodec::<T, U>::raw_decoder(BufferSettings::default()))
    }
}

/// prost's decoder; a request's decode error re-coded INVALID_ARGUMENT.
#[derive(Debug, Clone)]
pub struct IarDecoder<U>(ProstDecoder<U>);

/// The proto name of a generated message type (`iar.v1.MoveAbsoluteRequest`).
fn message_name<U>() -> &'static str {
    let full = std::any::type_name::<U>();
    full.rsplit("::").next().unwrap_or(full)
}

impl<U: prost::Message + Default> Decoder for IarDecoder<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        self.0.decode(buf).map_err(|e| {
            let name = message_name::<U>();
            if REQUEST_TYPES.contains(&name) {
                Status::invalid_argument(format!(
                    "the request could not be decoded as iar.v1.{name}: {}",
                    e.message()
                ))
            } else {
                e
            }
        })
    }

    fn buffer_settings(&self) -> BufferSettings {
        self.0.buffer_settings()
    }
}

/// The request's body checked for gRPC framing as it arrives, for every RPC: each
/// message's 5-byte header (a compression flag of 0 or 1, the length), the body not
/// ending inside a header or a message, and — for an RPC that takes one request
/// message — at least one message. A fault is the body's error, an INVALID_ARGUMENT
/// `Status`, which tonic's decoder passes on as the call's status (it answered
/// INTERNAL, "Unexpected EOF decoding stream." / "Missing request message.").
pub fn checked_request(
    req: tonic::codegen::http::Request<tonic::body::Body>,
) -> tonic::codegen::http::Request<tonic::body::Body> {
    let path = req.uri().path();
    let single = SINGLE_REQUEST_PATHS.contains(&path);
    let rpc = clip_path(path);
    req.map(|body| {
        tonic::body::Body::new(CheckedBody {
            inner: body,
            header: [0; 5],
            header_len: 0,
            body_left: 0,
            body_len: 0,
            messages: 0,
            single,
            rpc,
            failed: false,
        })
    })
}

/// The path as a caller sent it, bounded (it is quoted in errors).
fn clip_path(path: &str) -> String {
    crate::daemon::clip(path)
}

const HEADER_BYTES: usize = 5;

struct CheckedBody {
    inner: tonic::body::Body,
    header: [u8; HEADER_BYTES],
    /// Header bytes read of the message being read (5: its body is being read).
    header_len: usize,
    /// Bytes of the current message still to come, and its announced length.
    body_left: usize,
    body_len: usize,
    messages: u64,
    single: bool,
    rpc: String,
    failed: bool,
}

impl CheckedBody {
    /// Walks one chunk through the framing; the first fault found.
    fn scan(&mut self, mut chunk: &[u8]) -> Result<(), Status> {
        while !chunk.is_empty() {
            if self.header_len < HEADER_BYTES {
                let n = (HEADER_BYTES - self.header_len).min(chunk.len());
                self.header[self.header_len..self.header_len + n].copy_from_slice(&chunk[..n]);
                self.header_len += n;
                chunk = &chunk[n..];
                if self.header_len == HEADER_BYTES {
                    let flag = self.header[0];
                    if flag > 1 {
                        return Err(Status::invalid_argument(format!(
                            "{}: gRPC message {} has compression flag {flag} (0 or 1)",
                            self.rpc,
                            self.messages + 1
                        )));
                    }
                    let len = u32::from_be_bytes([
                        self.header[1],
                        self.header[2],
                        self.header[3],
                        self.header[4],
                    ]) as usize;
                    self.messages += 1;
                    self.body_len = len;
                    self.body_left = len;
                    if len == 0 {
                        self.header_len = 0;
                    }
                }
            } else {
                let n = self.body_left.min(chunk.len());
                self.body_left -= n;
                chunk = &chunk[n..];
                if self.body_left == 0 {
                    self.header_len = 0;
                }
            }
        }
        Ok(())
    }

    /// At the body's end: a message or header cut short, or no message at all.
    fn at_end(&self) -> Result<(), Status> {
        if self.header_len == HEADER_BYTES && self.body_left > 0 {
            return Err(Status::invalid_argument(format!(
                "{}: gRPC message {} announces {} bytes and the request ended after {}",
                self.rpc,
                self.messages,
                self.body_len,
                self.body_len - self.body_left
            )));
        }
        if self.header_len > 0 && self.header_len < HEADER_BYTES {
            return Err(Status::invalid_argument(format!(
                "{}: the request ended inside a gRPC message header ({} of 5 bytes)",
                self.rpc, self.header_len
            )));
        }
        if self.single && self.messages == 0 {
            return Err(Status::invalid_argument(format!(
                "{}: the request carries no message (this RPC takes one)",
                self.rpc
            )));
        }
        Ok(())
    }
}

impl http_body::Body for CheckedBody {
    type Data = tonic::codegen::Bytes;
    type Error = Status;

    fn poll_frame(
        mut self: std::pin::Pin<&mut Self>,
        cx: &mut std::task::Context<'_>,
    ) -> std::task::Poll<Option<Result<http_body::Frame<tonic::codegen::Bytes>, Status>>> {
        use std::task::Poll;
        let this = &mut *self;
        if this.failed {
            return Poll::Ready(None);
        }
        let fail = |this: &mut CheckedBody, s: Status| {
            this.failed = true;
            Poll::Ready(Some(Err(s)))
        };
        match std::pin::Pin::new(&mut this.inner).poll_frame(cx) {
            Poll::Pending => Poll::Pending,
            Poll::Ready(Some(Ok(frame))) => {
                if let Some(data) = frame.data_ref() {
                    if let Err(s) = this.scan(data) {
                        return fail(this, s);
                    }
                }
                Poll::Ready(Some(Ok(frame)))
            }
            Poll::Ready(Some(Err(e))) => Poll::Ready(Some(Err(e))),
            Poll::Ready(None) => match this.at_end() {
                Ok(()) => Poll::Ready(None),
                Err(s) => fail(this, s),
            },
        }
    }

    fn is_end_stream(&self) -> bool {
        // The end is where the framing is checked: never skipped.
        self.failed
    }

    fn size_hint(&self) -> http_body::SizeHint {
        self.inner.size_hint()
    }
}
