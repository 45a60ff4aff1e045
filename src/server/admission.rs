//! Unary gRPC calls wait for a permit before tonic reads their message: tonic decodes a unary
//! request whole (up to the message limit, 3.3 MB by default) before the service sees it, so
//! without a bound many connections with many unary calls in flight would each have a message
//! in memory. Until its permit comes a call's message stays with the client, held back by
//! HTTP/2 flow control. The streaming `Track` call reads one message at a time, only once the
//! previous frame is answered, and needs no permit.

use std::sync::Arc;
use std::task::{Context, Poll};

use tokio::sync::Semaphore;
use tonic::codegen::{BoxFuture, Service};
use tonic::server::NamedService;

#[derive(Clone)]
pub struct UnaryAdmission<S> {
    inner: S,
    permits: Arc<Semaphore>,
}

impl<S> UnaryAdmission<S> {
    pub fn new(inner: S, permits: usize) -> Self {
        UnaryAdmission {
            inner,
            permits: Arc::new(Semaphore::new(permits.max(1))),
        }
    }
}

/// The one streaming method: its messages are read one by one by the service itself.
const STREAMING_PATH: &str = "/bevtrack.v1.Tracker/Track";

impl<S, B> Service<axum::http::Request<B>> for UnaryAdmission<S>
where
    S: Service<axum::http::Request<B>> + Clone + Send + 'static,
    S::Future: Send + 'static,
    B: Send + 'static,
{
    type Response = S::Response;
    type Error = S::Error;
    type Future = BoxFuture<S::Response, S::Error>;

    fn poll_ready(&mut self, cx: &mut Context<'_>) -> Poll<Result<(), S::Error>> {
        self.inner.poll_ready(cx)
    }

    fn call(&mut self, request: axum::http::Request<B>) -> Self::Future {
        // The clone that was polled ready serves this call (tower's usual swap).
        let clone = self.inner.clone();
        let mut inner = std::mem::replace(&mut self.inner, clone);
        if request.uri().path() == STREAMING_PATH {
            return Box::pin(inner.call(request));
        }
        let permits = self.permits.clone();
        Box::pin(async move {
            // The semaphore is never closed, so the permit always comes.
            let _permit = permits.acquire_owned().await;
            inner.call(request).await
        })
    }
}

impl<S: NamedService> NamedService for UnaryAdmission<S> {
    const NAME: &'static str = S::NAME;
}

#[cfg(test)]
mod tests {
    use std::convert::Infallible;
    use std::future::Future;
    use std::pin::Pin;
    use std::time::Duration;

    use super::*;

    /// A service whose calls finish only when their gate opens.
    #[derive(Clone)]
    struct Gated(Arc<tokio::sync::Notify>);

    impl Service<axum::http::Request<()>> for Gated {
        type Response = &'static str;
        type Error = Infallible;
        type Future = Pin<Box<dyn Future<Output = Result<&'static str, Infallible>> + Send>>;

        fn poll_ready(&mut self, _cx: &mut Context<'_>) -> Poll<Result<(), Infallible>> {
            Poll::Ready(Ok(()))
        }

        fn call(&mut self, _r: axum::http::Request<()>) -> Self::Future {
            let gate = self.0.clone();
            Box::pin(async move {
                gate.notified().await;
                Ok("done")
            })
        }
    }

    fn request(path: &str) -> axum::http::Request<()> {
        axum::http::Request::builder().uri(path).body(()).unwrap()
    }

    #[tokio::test]
    async fn unary_calls_past_the_permits_wait_and_streams_do_not() {
        let gate = Arc::new(tokio::sync::Notify::new());
        let mut admission = UnaryAdmission::new(Gated(gate.clone()), 1);
        let first = tokio::spawn(admission.call(request("/bevtrack.v1.Tracker/TrackFrame")));
        tokio::time::sleep(Duration::from_millis(20)).await;
        let second = tokio::spawn(admission.call(request("/bevtrack.v1.Tracker/TrackFrame")));
        let stream = tokio::spawn(admission.call(request(STREAMING_PATH)));
        tokio::time::sleep(Duration::from_millis(20)).await;
        // The stream and the first call are at the service; the second waits for the permit,
        // so this gate opening does not reach it.
        gate.notify_waiters();
        assert_eq!(stream.await.unwrap(), Ok("done"));
        assert_eq!(first.await.unwrap(), Ok("done"));
        tokio::time::sleep(Duration::from_millis(20)).await;
        assert!(!second.is_finished(), "the second call passed the permit");
        gate.notify_waiters();
        assert_eq!(second.await.unwrap(), Ok("done"));
    }
}
