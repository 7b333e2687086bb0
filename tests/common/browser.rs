//! A real headless Chromium for the page tests, driven over the DevTools protocol through a pipe
//! (`--remote-debugging-pipe`: commands go to the browser's fd 3, replies and events come from its fd 4, each
//! one JSON message ended by a NUL byte). The pipe needs no port, no websocket and no crate beyond
//! serde_json; the few commands the tests use are plain JSON.
//!
//! Every page is opened with the network emulated offline, and every request and console message is kept, so
//! that a test can fail on a page that reaches outside or logs an error.
#![allow(dead_code)]

use std::fs::File;
use std::io::{BufRead, BufReader, Write};
use std::os::fd::{FromRawFd, RawFd};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::mpsc::{channel, Receiver};
use std::time::{Duration, Instant};

use serde_json::{json, Value};

/// How long one command may take before the test fails.
const REPLY_TIMEOUT: Duration = Duration::from_secs(60);

/// The browser on PATH, if installed (`.ci/run` installs Debian's `chromium`).
pub fn chromium() -> Option<PathBuf> {
    std::env::var_os("PATH").and_then(|paths| {
        std::env::split_paths(&paths)
            .map(|d| d.join("chromium"))
            .find(|p| p.is_file())
    })
}

/// One running browser with a fresh profile.
pub struct Browser {
    child: Child,
    to: File,
    from: Receiver<Value>,
    next: u64,
    /// Every event received so far, in order.
    pub events: Vec<Value>,
    _profile: tempfile::TempDir,
}

fn pipe() -> (RawFd, RawFd) {
    let mut fds = [0; 2];
    assert_eq!(
        unsafe { libc::pipe2(fds.as_mut_ptr(), libc::O_CLOEXEC) },
        0,
        "pipe2"
    );
    (fds[0], fds[1])
}

impl Browser {
    /// Starts the browser, or `None` with a notice when it is not installed.
    pub fn launch() -> Option<Browser> {
        let Some(exe) = chromium() else {
            eprintln!("skipped the browser checks: chromium not installed (.ci/run installs it)");
            return None;
        };
        let profile = tempfile::tempdir().expect("profile folder");
        let (cmd_read, cmd_write) = pipe();
        let (res_read, res_write) = pipe();
        let mut command = Command::new(exe);
        command
            .args([
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--disable-background-networking",
                "--disable-component-update",
                "--disable-sync",
                "--disable-quic",
                "--no-first-run",
                "--no-default-browser-check",
                "--hide-scrollbars",
                "--remote-debugging-pipe",
                &format!("--user-data-dir={}", profile.path().display()),
                "about:blank",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null());
        // SAFETY: only async-signal-safe calls between fork and exec. The pipe ends are first copied above
        // fd 10, so that moving them to 3 and 4 never overwrites one with the other; dup2 clears close-on-exec.
        unsafe {
            command.pre_exec(move || {
                let a = libc::fcntl(cmd_read, libc::F_DUPFD, 10);
                let b = libc::fcntl(res_write, libc::F_DUPFD, 10);
                if a < 0 || b < 0 || libc::dup2(a, 3) < 0 || libc::dup2(b, 4) < 0 {
                    return Err(std::io::Error::last_os_error());
                }
                Ok(())
            });
        }
        let child = command.spawn().expect("start chromium");
        unsafe {
            libc::close(cmd_read);
            libc::close(res_write);
        }
        let to = unsafe { File::from_raw_fd(cmd_write) };
        let from = unsafe { File::from_raw_fd(res_read) };
        let (tx, rx) = channel();
        std::thread::spawn(move || {
            let mut reader = BufReader::new(from);
            loop {
                let mut msg = Vec::new();
                match reader.read_until(0, &mut msg) {
                    Ok(0) | Err(_) => return,
                    Ok(_) => {
                        msg.pop();
                        let value = serde_json::from_slice(&msg).expect("the browser sends JSON");
                        if tx.send(value).is_err() {
                            return;
                        }
                    }
                }
            }
        });
        Some(Browser {
            child,
            to,
            from: rx,
            next: 0,
            events: Vec::new(),
            _profile: profile,
        })
    }

    /// Sends one command (to a page's session, or to the browser) and returns its result; an error reply
    /// fails the test.
    fn call(&mut self, session: Option<&str>, method: &str, params: Value) -> Value {
        self.next += 1;
        let id = self.next;
        let mut msg = json!({"id": id, "method": method, "params": params});
        if let Some(s) = session {
            msg["sessionId"] = json!(s);
        }
        let mut bytes = serde_json::to_vec(&msg).unwrap();
        bytes.push(0);
        self.to.write_all(&bytes).expect("write to the browser");
        let reply = self.receive_until(&format!("reply to {method}"), |m| m["id"] == id);
        if let Some(err) = reply.get("error") {
            panic!("{method} failed: {err}");
        }
        reply["result"].clone()
    }

    /// Receives messages, keeping them as events, until one is `wanted`, which it returns (and keeps too
    /// unless it is a reply); fails the test after [`REPLY_TIMEOUT`].
    fn receive_until(&mut self, what: &str, wanted: impl Fn(&Value) -> bool) -> Value {
        let deadline = Instant::now() + REPLY_TIMEOUT;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            let msg = self
                .from
                .recv_timeout(left)
                .unwrap_or_else(|_| panic!("no {what} within {REPLY_TIMEOUT:?}"));
            let found = wanted(&msg);
            if msg.get("id").is_none() {
                self.events.push(msg.clone());
            }
            if found {
                return msg;
            }
        }
    }

    /// Waits until an event `method` of `session` has arrived (or had arrived), and returns it.
    fn wait_event(&mut self, session: &str, method: &str) -> Value {
        let seen = |e: &Value| e["method"] == method && e["sessionId"] == session;
        if let Some(e) = self.events.iter().find(|e| seen(e)) {
            return e.clone();
        }
        self.receive_until(method, seen)
    }

    /// A new tab of `width` × `height` CSS pixels, offline, with console, log and network events kept.
    pub fn page(&mut self, width: u32, height: u32) -> Page<'_> {
        let target = self.call(None, "Target.createTarget", json!({"url": "about:blank"}));
        let attached = self.call(
            None,
            "Target.attachToTarget",
            json!({"targetId": target["targetId"], "flatten": true}),
        );
        let session = attached["sessionId"].as_str().unwrap().to_string();
        let mut page = Page {
            browser: self,
            session,
        };
        for domain in ["Page", "Runtime", "Log", "Network"] {
            page.call(&format!("{domain}.enable"), json!({}));
        }
        page.call(
            "Network.emulateNetworkConditions",
            json!({"offline": true, "latency": 0, "downloadThroughput": -1, "uploadThroughput": -1}),
        );
        page.call(
            "Emulation.setDeviceMetricsOverride",
            json!({"width": width, "height": height, "deviceScaleFactor": 1, "mobile": false}),
        );
        page
    }
}

impl Drop for Browser {
    fn drop(&mut self) {
        let _ = self
            .to
            .write_all(b"{\"id\":0,\"method\":\"Browser.close\",\"params\":{}}\0");
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if let Ok(Some(_)) = self.child.try_wait() {
                return;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// One tab.
pub struct Page<'a> {
    browser: &'a mut Browser,
    session: String,
}

impl Page<'_> {
    /// Sends a command to this tab.
    pub fn call(&mut self, method: &str, params: Value) -> Value {
        let session = self.session.clone();
        self.browser.call(Some(&session), method, params)
    }

    /// Opens a file and waits for its load event.
    pub fn open(&mut self, path: &Path) {
        let url = format!("file://{}", path.canonicalize().unwrap().display());
        self.call("Page.navigate", json!({ "url": url }));
        let session = self.session.clone();
        self.browser.wait_event(&session, "Page.loadEventFired");
    }

    /// The value of a JavaScript expression (awaited if a promise); an exception fails the test.
    pub fn eval(&mut self, expression: &str) -> Value {
        let r = self.call(
            "Runtime.evaluate",
            json!({"expression": expression, "returnByValue": true, "awaitPromise": true}),
        );
        if let Some(e) = r.get("exceptionDetails") {
            panic!("{expression}: {e}");
        }
        r["result"]["value"].clone()
    }

    /// Waits until `expression` is truthy, and returns its value.
    pub fn wait_for(&mut self, expression: &str) -> Value {
        let deadline = Instant::now() + REPLY_TIMEOUT;
        loop {
            let v = self.eval(expression);
            if !(v.is_null() || v == false || v == "" || v == 0) {
                return v;
            }
            assert!(Instant::now() < deadline, "never true: {expression}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// A real mouse click (press and release) at the centre of the first element matching `selector`.
    pub fn click(&mut self, selector: &str) {
        let at = self.eval(&format!(
            "(() => {{ const e = document.querySelector({selector:?}); if (!e) return null; \
             e.scrollIntoView({{block: 'nearest'}}); const r = e.getBoundingClientRect(); \
             return [r.left + r.width / 2, r.top + r.height / 2]; }})()"
        ));
        assert!(at.is_array(), "no element {selector}");
        let (x, y) = (at[0].as_f64().unwrap(), at[1].as_f64().unwrap());
        for kind in ["mouseMoved", "mousePressed", "mouseReleased"] {
            self.call(
                "Input.dispatchMouseEvent",
                json!({"type": kind, "x": x, "y": y, "button": "left", "clickCount": 1}),
            );
        }
    }

    /// Focuses the element matching `selector` and types `text` into it, as a keyboard would.
    pub fn type_into(&mut self, selector: &str, text: &str) {
        self.eval(&format!("document.querySelector({selector:?}).focus()"));
        self.call("Input.insertText", json!({ "text": text }));
    }

    /// A PNG of the tab as it shows now.
    pub fn screenshot(&mut self) -> Vec<u8> {
        use base64::Engine as _;
        let shot = self.call("Page.captureScreenshot", json!({"format": "png"}));
        base64::engine::general_purpose::STANDARD
            .decode(shot["data"].as_str().unwrap())
            .expect("base64 PNG")
    }

    /// Console errors, uncaught exceptions and error log entries (failed loads, refused requests) so far.
    pub fn errors(&self) -> Vec<String> {
        self.browser
            .events
            .iter()
            .filter(|e| e["sessionId"] == self.session.as_str())
            .filter_map(|e| {
                let p = &e["params"];
                match e["method"].as_str()? {
                    "Runtime.exceptionThrown" => Some(p["exceptionDetails"].to_string()),
                    "Runtime.consoleAPICalled"
                        if p["type"] == "error" || p["type"] == "warning" =>
                    {
                        Some(p["args"].to_string())
                    }
                    "Log.entryAdded"
                        if p["entry"]["level"] == "error" || p["entry"]["level"] == "warning" =>
                    {
                        Some(p["entry"].to_string())
                    }
                    _ => None,
                }
            })
            .collect()
    }

    /// The URL of every request the tab made.
    pub fn requests(&self) -> Vec<String> {
        self.browser
            .events
            .iter()
            .filter(|e| e["sessionId"] == self.session.as_str())
            .filter(|e| e["method"] == "Network.requestWillBeSent")
            .map(|e| {
                e["params"]["request"]["url"]
                    .as_str()
                    .unwrap_or("")
                    .to_string()
            })
            .collect()
    }
}
