//! The browser viewer: one self-contained page (`index.html`, its script inline, no CDN and no
//! network) written next to a .glb, and a small HTTP server on 127.0.0.1 that serves the page
//! and the map. The page is our own WebGL2 code: it parses the .glb, sorts the splats by view
//! depth every frame and blends them in linear light, and draws the trajectories, keyframe
//! cameras, base stations, virtual anchors and walls, with orbit controls and a keyframe picker.

use datasets_synth::files;
use std::io::{BufRead, BufReader, Write};
use std::net::{TcpListener, TcpStream};
use std::path::{Path, PathBuf};
use std::time::Duration;

/// The page, script and styles inline.
pub const PAGE: &str = include_str!("index.html");

/// Writes `index.html` beside `glb` (atomically); returns its path.
pub fn write_page(glb: &Path) -> std::io::Result<PathBuf> {
    let dir = glb.parent().unwrap_or(Path::new("."));
    let name = glb
        .file_name()
        .and_then(|n| n.to_str())
        .ok_or_else(|| std::io::Error::other(format!("{}: not a file name", glb.display())))?;
    let page = PAGE.replace("__MAP_URL__", &url_escape(name));
    let path = dir.join("index.html");
    files::write_atomic(&path, page.as_bytes()).map_err(std::io::Error::other)?;
    Ok(path)
}

fn url_escape(name: &str) -> String {
    name.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'_' | b'.' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

/// A server bound to 127.0.0.1 serving the files of one folder: the page and the map.
#[derive(Debug)]
pub struct Server {
    listener: TcpListener,
    dir: PathBuf,
}

impl Server {
    /// Binds 127.0.0.1:`port` (0: any free port) to serve `dir`.
    pub fn bind(dir: &Path, port: u16) -> std::io::Result<Self> {
        let listener = TcpListener::bind(("127.0.0.1", port))?;
        Ok(Self {
            listener,
            dir: dir.to_owned(),
        })
    }

    /// The bound port.
    pub fn port(&self) -> std::io::Result<u16> {
        Ok(self.listener.local_addr()?.port())
    }

    /// Serves until the process ends, one thread per connection.
    pub fn serve(&self) -> std::io::Result<()> {
        for stream in self.listener.incoming() {
            let Ok(stream) = stream else { continue };
            let dir = self.dir.clone();
            std::thread::spawn(move || {
                if let Err(e) = handle(stream, &dir) {
                    eprintln!("view: {e}");
                }
            });
        }
        Ok(())
    }
}

fn content_type(name: &str) -> &'static str {
    match name.rsplit('.').next() {
        Some("html") => "text/html; charset=utf-8",
        Some("glb") => "model/gltf-binary",
        Some("json") => "application/json",
        Some("png") => "image/png",
        _ => "application/octet-stream",
    }
}

fn respond(stream: &mut TcpStream, status: &str, ty: &str, body: &[u8]) -> std::io::Result<()> {
    write!(
        stream,
        "HTTP/1.1 {status}\r\nContent-Type: {ty}\r\nContent-Length: {}\r\nCache-Control: no-store\r\nConnection: close\r\n\r\n",
        body.len()
    )?;
    stream.write_all(body)?;
    stream.flush()
}

/// One request: GET of a plain file name in `dir` (`/` is `index.html`); nothing else.
fn handle(mut stream: TcpStream, dir: &Path) -> std::io::Result<()> {
    stream.set_read_timeout(Some(Duration::from_secs(10)))?;
    let mut reader = BufReader::new(stream.try_clone()?);
    let mut line = String::new();
    reader.read_line(&mut line)?;
    // Drain the headers (bounded).
    let mut header = String::new();
    for _ in 0..100 {
        header.clear();
        if reader.read_line(&mut header)? == 0 || header == "\r\n" || header == "\n" {
            break;
        }
    }
    let mut parts = line.split_whitespace();
    let (method, target) = (parts.next().unwrap_or(""), parts.next().unwrap_or(""));
    if method != "GET" {
        return respond(
            &mut stream,
            "405 Method Not Allowed",
            "text/plain",
            b"GET only\n",
        );
    }
    let path = target.split('?').next().unwrap_or("/");
    let name = if path == "/" {
        "index.html"
    } else {
        &path[1..]
    };
    let plain = !name.is_empty()
        && name
            .bytes()
            .all(|b| b.is_ascii_alphanumeric() || matches!(b, b'-' | b'_' | b'.'))
        && !name.starts_with('.');
    if !plain {
        return respond(&mut stream, "404 Not Found", "text/plain", b"not found\n");
    }
    match std::fs::read(dir.join(name)) {
        Ok(body) => respond(&mut stream, "200 OK", content_type(name), &body),
        Err(_) => respond(&mut stream, "404 Not Found", "text/plain", b"not found\n"),
    }
}
