//! The web viewer's static files, embedded at build time (see `build.rs`): `/` and
//! `/scenes/{id}/view` answer the single-page app, `/assets/...` its scripts and styles. They
//! carry no data, so they need no API key: the page asks for the key and sends it on every API
//! call. For work on the viewer, `LIGHTSPLAT_WEB_DIR=web/dist` serves the files from that folder
//! instead (rebuild with `npm run build` and reload, without rebuilding the binary).

use std::borrow::Cow;

use axum::extract::Path;
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::Router;

include!(concat!(env!("OUT_DIR"), "/web_assets.rs"));

/// `/`, `/scenes/{id}/view` and `/assets/{*path}` (outside openapi.yaml: pages, not API).
/// Gzipped for clients that accept it (the bundle: 3.3 MB, about a quarter of that gzipped).
pub fn routes<S: Clone + Send + Sync + 'static>() -> Router<S> {
    Router::new()
        .route("/", get(index))
        .route("/scenes/{id}/view", get(view))
        .route("/assets/{*path}", get(assets))
        .layer(tower_http::compression::CompressionLayer::new())
}

/// Whether the viewer was built into this binary.
pub fn built() -> bool {
    asset("index.html").is_some()
}

fn asset(path: &str) -> Option<Cow<'static, [u8]>> {
    if let Some(dir) = std::env::var_os("LIGHTSPLAT_WEB_DIR") {
        // Only plain relative names: no way out of the folder.
        if path
            .split('/')
            .any(|c| c.is_empty() || c == "." || c == "..")
        {
            return None;
        }
        return std::fs::read(std::path::Path::new(&dir).join(path))
            .ok()
            .map(Cow::Owned);
    }
    ASSETS
        .iter()
        .find(|(p, _)| *p == path)
        .map(|(_, b)| Cow::Borrowed(*b))
}

fn content_type(path: &str) -> &'static str {
    match path.rsplit('.').next().unwrap_or("") {
        "html" => "text/html; charset=utf-8",
        "js" | "mjs" => "text/javascript; charset=utf-8",
        "css" => "text/css; charset=utf-8",
        "json" | "map" => "application/json",
        "wasm" => "application/wasm",
        "svg" => "image/svg+xml",
        "png" => "image/png",
        "ico" => "image/x-icon",
        "woff2" => "font/woff2",
        _ => "application/octet-stream",
    }
}

const NOT_BUILT: &str = r#"<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>LightSplat</title></head>
<body style="font-family: sans-serif; max-width: 40em; margin: 3em auto; line-height: 1.5">
<h1>LightSplat</h1>
<p>The web viewer was not built into this binary. Build it, then the binary:</p>
<pre>bash scripts/setup.sh        # runs npm ci and npm run build in web/
cargo build --release</pre>
<p>(or by hand: <code>cd web &amp;&amp; npm ci &amp;&amp; npm run build</code>). The HTTP API works
without it: see <a href="/openapi.yaml">/openapi.yaml</a>.</p>
</body></html>
"#;

/// The single-page app; never cached, so a new binary's assets are picked up.
pub async fn index() -> Response {
    let mut r = match asset("index.html") {
        Some(b) => ([(header::CONTENT_TYPE, content_type("index.html"))], b).into_response(),
        None => (
            [(header::CONTENT_TYPE, "text/html; charset=utf-8")],
            NOT_BUILT,
        )
            .into_response(),
    };
    r.headers_mut()
        .insert(header::CACHE_CONTROL, HeaderValue::from_static("no-cache"));
    r
}

/// `/scenes/{id}/view`: the same page; it opens the scene named in its path.
pub async fn view(Path(_id): Path<String>) -> Response {
    index().await
}

/// `/assets/{*path}`: hashed file names (the bundler's), so cached for good.
pub async fn assets(Path(path): Path<String>) -> Response {
    let key = format!("assets/{path}");
    match asset(&key) {
        Some(b) => {
            let mut r = ([(header::CONTENT_TYPE, content_type(&key))], b).into_response();
            r.headers_mut().insert(
                header::CACHE_CONTROL,
                HeaderValue::from_static("public, max-age=31536000, immutable"),
            );
            r
        }
        None => (
            StatusCode::NOT_FOUND,
            [(header::CONTENT_TYPE, "text/plain; charset=utf-8")],
            format!("no asset {key}"),
        )
            .into_response(),
    }
}
