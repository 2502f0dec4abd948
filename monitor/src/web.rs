//! The web face: one page (HTML, JS and CSS embedded in the binary, no CDN)
//! that draws the map as SVG, edges coloured by slowdown against the
//! distance heuristic and robots as markers, and keeps it up to date.
//!
//! Routes: `/` (the page), `/app.js`, `/style.css`, `/api/state` (the
//! [`Snapshot`](crate::state::Snapshot)), `/api/map` (the
//! [`MapSnapshot`](crate::state::MapSnapshot), 404 while unknown) and
//! `/events`, server-sent events. `/events` sends the current state and a
//! `retry` hint and then ends, so that `EventSource` reconnects at that
//! pace: a live stream without holding a connection per page (a stream that
//! never ends would need a `Stream` crate this workspace does not carry).

use std::net::SocketAddr;
use std::sync::{Arc, Mutex};

use axum::extract::State;
use axum::http::{header, StatusCode};
use axum::response::{Html, IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};

use crate::state::FleetState;

const INDEX_HTML: &str = include_str!("web/index.html");
const APP_JS: &str = include_str!("web/app.js");
const STYLE_CSS: &str = include_str!("web/style.css");
/// How soon `EventSource` reconnects to `/events`, ms.
pub const SSE_RETRY_MS: u64 = 500;

type Shared = Arc<Mutex<FleetState>>;

/// The monitor's web application on `shared`.
pub fn router(shared: Shared) -> Router {
    Router::new()
        .route("/", get(index))
        .route(
            "/app.js",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/javascript; charset=utf-8")],
                    APP_JS,
                )
            }),
        )
        .route(
            "/style.css",
            get(|| async {
                (
                    [(header::CONTENT_TYPE, "text/css; charset=utf-8")],
                    STYLE_CSS,
                )
            }),
        )
        .route("/api/state", get(api_state))
        .route("/api/map", get(api_map))
        .route("/events", get(events))
        .with_state(shared)
}

async fn index() -> Html<&'static str> {
    Html(INDEX_HTML)
}

async fn api_state(State(shared): State<Shared>) -> Response {
    let snap = crate::lock(&shared).snapshot();
    no_cache(Json(snap).into_response())
}

async fn api_map(State(shared): State<Shared>) -> Response {
    let (map, err) = {
        let s = crate::lock(&shared);
        (s.map_snapshot(), s.map_error().map(str::to_string))
    };
    match map {
        Some(m) => no_cache(Json(m).into_response()),
        None => {
            let error = err.unwrap_or_else(|| "no agent has reported its map yet".to_string());
            no_cache(
                (
                    StatusCode::NOT_FOUND,
                    Json(serde_json::json!({ "error": error })),
                )
                    .into_response(),
            )
        }
    }
}

/// One server-sent event: `event: state`, the snapshot as `data`.
pub fn sse_body(state: &FleetState) -> String {
    let data = serde_json::to_string(&state.snapshot()).unwrap_or_else(|_| "{}".into());
    format!("retry: {SSE_RETRY_MS}\nevent: state\ndata: {data}\n\n")
}

async fn events(State(shared): State<Shared>) -> Response {
    let body = sse_body(&crate::lock(&shared));
    no_cache(([(header::CONTENT_TYPE, "text/event-stream")], body).into_response())
}

fn no_cache(mut r: Response) -> Response {
    r.headers_mut().insert(
        header::CACHE_CONTROL,
        header::HeaderValue::from_static("no-cache"),
    );
    r
}

/// Binds `addr`; returns the listener and the address actually bound (port 0 picks one).
pub async fn bind(addr: SocketAddr) -> std::io::Result<(tokio::net::TcpListener, SocketAddr)> {
    let listener = tokio::net::TcpListener::bind(addr).await?;
    let local = listener.local_addr()?;
    Ok((listener, local))
}

/// Serves until `stop` fires.
pub async fn serve(
    listener: tokio::net::TcpListener,
    shared: Shared,
    mut stop: tokio::sync::watch::Receiver<bool>,
) -> std::io::Result<()> {
    axum::serve(listener, router(shared))
        .with_graceful_shutdown(async move {
            let _ = stop.changed().await;
        })
        .await
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::state::Input;
    use mesh::Presence;

    #[test]
    fn the_page_is_self_contained() {
        assert!(INDEX_HTML.contains("app.js") && INDEX_HTML.contains("style.css"));
        for text in [INDEX_HTML, APP_JS, STYLE_CSS] {
            for bad in ["src=\"http", "href=\"http", "url(http", "import ", "cdn"] {
                assert!(!text.contains(bad), "no external resources ({bad})");
            }
        }
        assert!(
            APP_JS.contains("/api/state")
                && APP_JS.contains("/api/map")
                && APP_JS.contains("/events")
        );
        assert!(
            APP_JS.contains("robot"),
            "robots are marked with class=robot"
        );
    }

    #[test]
    fn sse_body_is_one_event_with_a_retry_hint() {
        let mut s = FleetState::new(None, protocol::receive::Trust::Plain);
        s.apply(0, Input::Presence(Presence::Joined("r1".into())));
        let body = sse_body(&s);
        assert!(body.starts_with("retry: 500\nevent: state\ndata: {"));
        assert!(body.ends_with("\n\n"));
        assert_eq!(body.matches('\n').count(), 4, "the JSON holds no newline");
        let data = body.lines().nth(2).unwrap().strip_prefix("data: ").unwrap();
        let v: serde_json::Value = serde_json::from_str(data).unwrap();
        assert_eq!(v["agents"][0]["id"], "r1");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn routes_answer_over_http() {
        let shared = Arc::new(Mutex::new(FleetState::new(
            None,
            protocol::receive::Trust::Plain,
        )));
        let (listener, addr) = bind("127.0.0.1:0".parse().unwrap()).await.unwrap();
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        let server = tokio::spawn(serve(listener, shared.clone(), stop_rx));
        let get = |path: &'static str| async move {
            use tokio::io::{AsyncReadExt, AsyncWriteExt};
            let mut c = tokio::net::TcpStream::connect(addr).await.unwrap();
            c.write_all(
                format!("GET {path} HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n").as_bytes(),
            )
            .await
            .unwrap();
            let mut out = String::new();
            c.read_to_string(&mut out).await.unwrap();
            out
        };
        assert!(get("/").await.contains("<svg"));
        assert!(get("/api/map").await.starts_with("HTTP/1.1 404"));
        shared.lock().unwrap().apply(
            0,
            Input::Status(Box::new(crate::state::tests::status(
                "r1",
                "map1",
                protocol::status::Position::Node { node: "p1".into() },
                1,
            ))),
        );
        let map = get("/api/map").await;
        assert!(
            map.starts_with("HTTP/1.1 200") && map.contains("\"nodes\""),
            "{map}"
        );
        let state = get("/api/state").await;
        assert!(state.contains("\"id\":\"r1\""), "{state}");
        let ev = get("/events").await;
        assert!(
            ev.contains("text/event-stream") && ev.contains("event: state"),
            "{ev}"
        );
        stop_tx.send(true).unwrap();
        server.await.unwrap().unwrap();
    }
}
