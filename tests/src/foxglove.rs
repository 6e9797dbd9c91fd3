//! A small Foxglove WebSocket client written from the protocol spec
//! (github.com/foxglove/ws-protocol, `foxglove.sdk.v1`), not from the server's code: JSON text
//! frames for control, binary frames for message data.

use std::collections::BTreeMap;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use serde_json::{Value, json};
use tungstenite::client::IntoClientRequest;
use tungstenite::stream::MaybeTlsStream;
use tungstenite::{Message, WebSocket};

/// A server channel from an `advertise`.
#[derive(Debug, Clone)]
pub struct Channel {
    pub id: u64,
    pub topic: String,
    pub schema_name: String,
    pub encoding: String,
}

/// One message received on a subscription.
#[derive(Debug, Clone)]
pub struct Received {
    pub topic: String,
    pub log_time_ns: u64,
    pub payload: Vec<u8>,
}

#[derive(Debug)]
pub struct FoxgloveClient {
    ws: WebSocket<MaybeTlsStream<TcpStream>>,
    pub server_info: Value,
    pub channels: BTreeMap<u64, Channel>,
    /// subscription id → topic
    subscriptions: BTreeMap<u32, String>,
    /// `status` messages the server sent (level, message).
    pub statuses: Vec<(u64, String)>,
    /// The server closed the connection (its run ended).
    pub closed: bool,
    next_sub: u32,
}

impl FoxgloveClient {
    /// Connects (retrying until `within`: the server may still be starting) and reads the
    /// server info.
    pub fn connect(addr: &str, within: Duration) -> FoxgloveClient {
        let start = Instant::now();
        let ws = loop {
            let mut req = format!("ws://{addr}").into_client_request().expect("request");
            req.headers_mut().insert("Sec-WebSocket-Protocol", "foxglove.sdk.v1".parse().expect("header"));
            match tungstenite::connect(req) {
                Ok((ws, resp)) => {
                    let proto = resp.headers().get("Sec-WebSocket-Protocol").map(|v| v.to_str().unwrap_or(""));
                    assert_eq!(proto, Some("foxglove.sdk.v1"), "server did not accept the subprotocol");
                    break ws;
                }
                Err(e) => {
                    assert!(start.elapsed() < within, "no Foxglove server at {addr} within {within:?}: {e}");
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
        };
        if let MaybeTlsStream::Plain(s) = ws.get_ref() {
            s.set_read_timeout(Some(Duration::from_millis(200))).expect("timeout");
        }
        let mut c = FoxgloveClient {
            ws,
            server_info: Value::Null,
            channels: BTreeMap::new(),
            subscriptions: BTreeMap::new(),
            statuses: Vec::new(),
            closed: false,
            next_sub: 1,
        };
        let deadline = Instant::now() + within;
        while c.server_info.is_null() {
            assert!(Instant::now() < deadline, "no serverInfo");
            c.poll();
        }
        c
    }

    /// Reads one frame if any arrives within the read timeout; returns message data.
    pub fn poll(&mut self) -> Option<Received> {
        let msg = match self.ws.read() {
            Ok(m) => m,
            Err(tungstenite::Error::Io(e))
                if matches!(e.kind(), std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut) =>
            {
                return None;
            }
            Err(tungstenite::Error::ConnectionClosed | tungstenite::Error::AlreadyClosed) => {
                self.closed = true;
                std::thread::sleep(Duration::from_millis(10));
                return None;
            }
            Err(e) => panic!("websocket: {e}"),
        };
        match msg {
            Message::Text(t) => {
                let v: Value = serde_json::from_str(&t).expect("server JSON");
                match v["op"].as_str() {
                    Some("serverInfo") => self.server_info = v,
                    Some("advertise") => {
                        for ch in v["channels"].as_array().expect("channels") {
                            let id = ch["id"].as_u64().expect("id");
                            self.channels.insert(
                                id,
                                Channel {
                                    id,
                                    topic: ch["topic"].as_str().expect("topic").into(),
                                    schema_name: ch["schemaName"].as_str().unwrap_or("").into(),
                                    encoding: ch["encoding"].as_str().unwrap_or("").into(),
                                },
                            );
                        }
                    }
                    Some("status") => self
                        .statuses
                        .push((v["level"].as_u64().unwrap_or(9), v["message"].as_str().unwrap_or("").into())),
                    _ => {}
                }
                None
            }
            Message::Binary(b) if b.first() == Some(&1) && b.len() >= 13 => {
                let sub = u32::from_le_bytes(b[1..5].try_into().expect("4"));
                let log_time_ns = u64::from_le_bytes(b[5..13].try_into().expect("8"));
                let topic = self.subscriptions.get(&sub).cloned().unwrap_or_default();
                Some(Received { topic, log_time_ns, payload: b[13..].to_vec() })
            }
            _ => None,
        }
    }

    /// Waits until `topic` is advertised and subscribes to it.
    pub fn subscribe(&mut self, topic: &str, within: Duration) {
        let deadline = Instant::now() + within;
        let id = loop {
            if let Some(c) = self.channels.values().find(|c| c.topic == topic) {
                break c.id;
            }
            assert!(Instant::now() < deadline, "{topic} never advertised; have {:?}", self.topics());
            self.poll();
        };
        let sub = self.next_sub;
        self.next_sub += 1;
        self.subscriptions.insert(sub, topic.into());
        self.send_text(json!({"op": "subscribe", "subscriptions": [{"id": sub, "channelId": id}]}));
    }

    pub fn topics(&self) -> Vec<String> {
        self.channels.values().map(|c| c.topic.clone()).collect()
    }

    /// Advertises a client channel (needs the server's clientPublish capability).
    pub fn advertise(&mut self, id: u32, topic: &str, encoding: &str) {
        self.send_text(
            json!({"op": "advertise", "channels": [{"id": id, "topic": topic, "encoding": encoding, "schemaName": ""}]}),
        );
    }

    /// Publishes on an advertised client channel.
    pub fn publish(&mut self, id: u32, payload: &[u8]) {
        let mut b = vec![1u8];
        b.extend_from_slice(&id.to_le_bytes());
        b.extend_from_slice(payload);
        self.ws.send(Message::Binary(b.into())).expect("send");
    }

    fn send_text(&mut self, v: Value) {
        self.ws.send(Message::Text(v.to_string().into())).expect("send");
    }

    /// Reads until `f` says done or `within` passes; returns whether it was done.
    pub fn until(&mut self, within: Duration, mut f: impl FnMut(&mut Self, Option<Received>) -> bool) -> bool {
        let deadline = Instant::now() + within;
        while Instant::now() < deadline {
            let r = self.poll();
            if f(self, r) {
                return true;
            }
        }
        false
    }
}

/// A free TCP port on loopback (bound and released; good enough for one test).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port()
}
