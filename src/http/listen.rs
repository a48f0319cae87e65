//! The accept loop: what `axum::serve` does, plus the bounds a public server needs. A cap
//! on open connections (more wait in the listen backlog, so file descriptors never run
//! out), a header timeout (slow or half-sent requests, and idle kept-alive connections, are
//! closed), a JSON 414 for an over-long request line (hyper's own 414 has no body), and a
//! graceful shutdown with a time bound.

use std::io;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use axum::Router;
use axum::extract::Request;
use axum::http::{HeaderValue, StatusCode, header};
use axum::middleware::Next;
use axum::response::{IntoResponse, Response};
use hyper_util::rt::{TokioIo, TokioTimer};
use hyper_util::server::graceful::GracefulShutdown;
use hyper_util::service::TowerToHyperService;
use tokio::io::{AsyncRead, AsyncReadExt, AsyncWrite, AsyncWriteExt, ReadBuf};
use tokio::net::{TcpListener, TcpStream};

use super::error::ApiError;

/// The bounds of the accept loop.
#[derive(Debug, Clone, Copy)]
pub struct ListenLimits {
    /// Connections open at once.
    pub max_connections: usize,
    /// Time to send a request's headers, and a kept-alive connection's idle time.
    pub header_timeout: Duration,
    /// Longest request line, bytes.
    pub max_uri_bytes: usize,
}

/// Serves `app` on `listener` until `stop` completes, then stops accepting, runs
/// `drain` (the service's own shutdown) and gives open connections up to `grace` to finish.
///
/// # Errors
/// None in practice: accept errors (such as running out of descriptors) are logged and
/// retried.
pub async fn serve(
    listener: TcpListener,
    app: Router,
    limits: ListenLimits,
    stop: impl std::future::Future<Output = ()>,
    drain: impl std::future::Future<Output = ()>,
    grace: Duration,
) -> io::Result<()> {
    let slots = Arc::new(tokio::sync::Semaphore::new(limits.max_connections.max(1)));
    let graceful = GracefulShutdown::new();
    let mut stop = std::pin::pin!(stop);
    loop {
        let permit = tokio::select! {
            p = slots.clone().acquire_owned() => match p {
                Ok(p) => p,
                Err(_) => break,
            },
            () = &mut stop => break,
        };
        let stream = tokio::select! {
            r = listener.accept() => match r {
                Ok((s, _)) => s,
                Err(e) => {
                    // EMFILE and the like: wait for descriptors instead of spinning.
                    tracing::warn!(error = %e, "accept failed");
                    tokio::time::sleep(Duration::from_millis(50)).await;
                    continue;
                }
            },
            () = &mut stop => break,
        };
        let _ = stream.set_nodelay(true);
        let app = app.clone();
        let watcher = graceful.watcher();
        tokio::spawn(async move {
            let _permit = permit;
            let Some(stream) = check_request_line(stream, limits).await else {
                return;
            };
            let mut builder = hyper::server::conn::http1::Builder::new();
            builder
                .timer(TokioTimer::new())
                .header_read_timeout(limits.header_timeout);
            let conn =
                builder.serve_connection(TokioIo::new(stream), TowerToHyperService::new(app));
            let _ = watcher.watch(conn).await;
        });
    }
    drop(listener);
    drain.await;
    tokio::select! {
        () = graceful.shutdown() => {}
        () = tokio::time::sleep(grace) => {
            tracing::warn!("connections still open after the grace period; closing them");
        }
    }
    Ok(())
}

/// Reads the first request line of a connection. Too long: answers a JSON 414 and closes
/// (`None`). Otherwise the connection with the bytes read put back in front. A client that
/// sends no full line within the header timeout is closed too.
async fn check_request_line(
    mut stream: TcpStream,
    limits: ListenLimits,
) -> Option<Prefixed<TcpStream>> {
    let mut head = Vec::with_capacity(1024);
    let mut chunk = [0u8; 4096];
    let read_line = async {
        loop {
            if head.windows(2).any(|w| w == b"\r\n") || head.len() > limits.max_uri_bytes {
                return true;
            }
            match stream.read(&mut chunk).await {
                Ok(0) | Err(_) => return false,
                Ok(n) => head.extend_from_slice(&chunk[..n]),
            }
        }
    };
    match tokio::time::timeout(limits.header_timeout, read_line).await {
        Ok(true) => {}
        Ok(false) | Err(_) => return None,
    }
    let line = head
        .windows(2)
        .position(|w| w == b"\r\n")
        .unwrap_or(head.len());
    if line > limits.max_uri_bytes {
        let body = uri_too_long_body(limits.max_uri_bytes);
        let answer = format!(
            "HTTP/1.1 414 URI Too Long\r\ncontent-type: application/json\r\n\
             content-length: {}\r\nconnection: close\r\n\r\n{body}",
            body.len()
        );
        let _ = stream.write_all(answer.as_bytes()).await;
        let _ = stream.shutdown().await;
        return None;
    }
    Some(Prefixed {
        head,
        pos: 0,
        inner: stream,
    })
}

/// The JSON error of an over-long request line, as [`ApiError`] shapes every error.
fn uri_too_long_error(limit: usize) -> ApiError {
    ApiError::new(
        StatusCode::URI_TOO_LONG,
        "uri_too_long",
        format!("the request line has more than {limit} bytes; send long input as a request body"),
    )
    .with_details(serde_json::json!({ "limit": limit }))
}

fn uri_too_long_body(limit: usize) -> String {
    serde_json::to_string(&uri_too_long_error(limit).body()).unwrap_or_default()
}

/// Middleware: the same 414 for a later request on a kept-alive connection, whose request
/// line [`check_request_line`] does not see. A URI over 64 KiB never reaches it: hyper
/// answers those with its own 414 (no body) and closes.
pub async fn reject_long_uri(limit: usize, req: Request, next: Next) -> Response {
    let len = req.uri().path_and_query().map_or(0, |pq| pq.as_str().len());
    if len > limit {
        let mut res = uri_too_long_error(limit).into_response();
        res.headers_mut()
            .insert(header::CONNECTION, HeaderValue::from_static("close"));
        return res;
    }
    next.run(req).await
}

/// A stream that yields `head[pos..]` before its inner stream's bytes.
struct Prefixed<S> {
    head: Vec<u8>,
    pos: usize,
    inner: S,
}

impl<S: AsyncRead + Unpin> AsyncRead for Prefixed<S> {
    fn poll_read(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &mut ReadBuf<'_>,
    ) -> Poll<io::Result<()>> {
        if self.pos < self.head.len() {
            let n = (self.head.len() - self.pos).min(buf.remaining());
            let start = self.pos;
            buf.put_slice(&self.head[start..start + n]);
            self.pos += n;
            if self.pos == self.head.len() {
                self.head = Vec::new();
                self.pos = 0;
            }
            return Poll::Ready(Ok(()));
        }
        Pin::new(&mut self.inner).poll_read(cx, buf)
    }
}

impl<S: AsyncWrite + Unpin> AsyncWrite for Prefixed<S> {
    fn poll_write(
        mut self: Pin<&mut Self>,
        cx: &mut Context<'_>,
        buf: &[u8],
    ) -> Poll<io::Result<usize>> {
        Pin::new(&mut self.inner).poll_write(cx, buf)
    }

    fn poll_flush(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_flush(cx)
    }

    fn poll_shutdown(mut self: Pin<&mut Self>, cx: &mut Context<'_>) -> Poll<io::Result<()>> {
        Pin::new(&mut self.inner).poll_shutdown(cx)
    }
}
