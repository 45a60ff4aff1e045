//! The gRPC codec of `bevtrack.v1`: prost's, except that a message that does not parse is the
//! sender's error. tonic answers it INTERNAL (the gRPC status-code table lists parse failures
//! under INTERNAL), which reads as the server's fault and lets any client provoke 5xx-class
//! answers; here it is INVALID_ARGUMENT, naming what prost could not parse.

use tonic::Status;
use tonic::codec::{BufferSettings, Codec, DecodeBuf, Decoder};
use tonic_prost::{ProstCodec, ProstDecoder, ProstEncoder};

#[derive(Debug, Clone)]
pub struct TrackerCodec<T, U>(ProstCodec<T, U>);

impl<T, U> Default for TrackerCodec<T, U> {
    fn default() -> Self {
        TrackerCodec(ProstCodec::default())
    }
}

impl<T, U> Codec for TrackerCodec<T, U>
where
    T: prost::Message + Send + 'static,
    U: prost::Message + Default + Send + 'static,
{
    type Encode = T;
    type Decode = U;
    type Encoder = ProstEncoder<T>;
    type Decoder = ParseErrorIsInvalid<U>;

    fn encoder(&mut self) -> Self::Encoder {
        self.0.encoder()
    }

    fn decoder(&mut self) -> Self::Decoder {
        ParseErrorIsInvalid(self.0.decoder())
    }
}

#[derive(Debug)]
pub struct ParseErrorIsInvalid<U>(ProstDecoder<U>);

impl<U: prost::Message + Default> Decoder for ParseErrorIsInvalid<U> {
    type Item = U;
    type Error = Status;

    fn decode(&mut self, buf: &mut DecodeBuf<'_>) -> Result<Option<U>, Status> {
        self.0.decode(buf).map_err(|e| {
            Status::invalid_argument(format!(
                "the message is not a valid {} protobuf: {}",
                std::any::type_name::<U>()
                    .rsplit("::")
                    .next()
                    .unwrap_or("request"),
                e.message()
            ))
        })
    }

    fn buffer_settings(&self) -> BufferSettings {
        self.0.buffer_settings()
    }
}
