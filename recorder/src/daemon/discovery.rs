//! ROS 2 discovery: liveliness subscribers for rmw_zenoh and bridge tokens,
//! and the thread that declares the data subscribers (with history) and the
//! recorder's subscriber tokens.

use super::intake::payload_bytes;
use super::state::{now_ns, Shared};
use crate::logging::Verdict;
use crate::ros2::{Ros2Channel, Ros2Style};
use std::collections::HashSet;
use std::sync::Arc;
use std::thread::JoinHandle;
use zenoh::Wait;

/// What discovery found: a publisher of a wanted topic.
enum Found {
    Rmw { source: usize, token: donkit_schemas::ros2::rmw::RmwToken },
    Bridge { source: usize, token: donkit_schemas::ros2::rmw::BridgeToken },
}

/// Declarations kept alive while recording.
enum Kept {
    Subscriber(zenoh_ext::AdvancedSubscriber<()>),
    Token(zenoh::liveliness::LivelinessToken),
}

/// ROS 2 discovery: liveliness subscribers feed a thread that declares the
/// data subscribers and the recorder's own subscriber tokens (declarations
/// are not made inside Zenoh callbacks).
pub(super) struct Ros2Runtime {
    liveliness: Vec<zenoh::pubsub::Subscriber<()>>,
    thread: Option<JoinHandle<Vec<Kept>>>,
    tx: Option<std::sync::mpsc::Sender<Option<Found>>>,
}

impl Ros2Runtime {
    pub(super) fn start(sh: &Arc<Shared>, session: &zenoh::Session) -> Result<Self, zenoh::Error> {
        use donkit_schemas::ros2::rmw::{BridgeToken, RmwToken, BRIDGE_PUBLISHERS_KEY};
        let (tx, rx) = std::sync::mpsc::channel::<Option<Found>>();
        let mut liveliness = Vec::new();
        for (i, src) in sh.cfg.ros2.source.iter().enumerate() {
            let tx = tx.clone();
            let sh2 = Arc::clone(sh);
            let key = match src.style {
                Ros2Style::RmwZenoh => donkit_schemas::ros2::rmw::rmw_tokens_key(src.domain),
                Ros2Style::Bridge => BRIDGE_PUBLISHERS_KEY.to_owned(),
            };
            let style = src.style;
            let sub = session
                .liveliness()
                .declare_subscriber(&key)
                .history(true)
                .callback(move |s: zenoh::sample::Sample| {
                    if s.kind() != zenoh::sample::SampleKind::Put {
                        return;
                    }
                    let k = s.key_expr().as_str();
                    let found = match style {
                        Ros2Style::RmwZenoh => match RmwToken::parse(k) {
                            Ok(Some(token)) => Some(Found::Rmw { source: i, token }),
                            Ok(None) => None,
                            Err(e) => {
                                sh2.log_token_problem(&e.to_string());
                                None
                            }
                        },
                        Ros2Style::Bridge => match BridgeToken::parse(k) {
                            Ok(token) => Some(Found::Bridge { source: i, token }),
                            Err(e) => {
                                sh2.log_token_problem(&e.to_string());
                                None
                            }
                        },
                    };
                    if let Some(f) = found {
                        let _ = tx.send(Some(f));
                    }
                })
                .wait()?;
            liveliness.push(sub);
        }
        let sh = Arc::clone(sh);
        let session = session.clone();
        let thread = std::thread::Builder::new()
            .name("ros2-discovery".into())
            .spawn(move || discovery_loop(&sh, &session, &rx))
            .map_err(|e| zenoh::Error::from(e.to_string()))?;
        Ok(Self { liveliness, thread: Some(thread), tx: Some(tx) })
    }

    pub(super) fn stop(mut self) {
        for l in self.liveliness.drain(..) {
            let _ = l.undeclare().wait();
        }
        if let Some(tx) = self.tx.take() {
            let _ = tx.send(None);
        }
        if let Some(t) = self.thread.take() {
            if let Ok(kept) = t.join() {
                for k in kept {
                    match k {
                        Kept::Subscriber(s) => {
                            let _ = s.undeclare().wait();
                        }
                        Kept::Token(t) => {
                            let _ = t.undeclare().wait();
                        }
                    }
                }
            }
        }
    }
}

impl Shared {
    /// A liveliness token we cannot read (another middleware version, an
    /// entity we do not know): not about a topic we record, so only logged,
    /// at a bounded rate.
    fn log_token_problem(&self, reason: &str) {
        if let Verdict::Log { suppressed } = self.log_limit.check("(liveliness)", "bad_token", now_ns()) {
            tracing::warn!(reason, suppressed, "liveliness token passed over");
        }
    }

    /// A ROS 2 problem that is not a message: counted under the topic (or
    /// token) and logged at a bounded rate.
    fn note_ros2_problem(&self, topic: &str, label: &'static str, reason: &str) {
        {
            let mut st = self.status();
            *st.topic(topic).rejected.entry(label.to_owned()).or_default() += 1;
            if label == "no_definition" {
                st.not_recorded.insert(topic.to_owned(), reason.to_owned());
            } else {
                st.errors += 1;
                st.last_error = Some(format!("{topic}: {reason}"));
            }
        }
        if let Verdict::Log { suppressed } = self.log_limit.check(topic, label, now_ns()) {
            tracing::warn!(topic, reason, suppressed, "ROS 2 topic not recorded");
        }
    }
}

fn discovery_loop(
    sh: &Arc<Shared>,
    session: &zenoh::Session,
    rx: &std::sync::mpsc::Receiver<Option<Found>>,
) -> Vec<Kept> {
    use donkit_schemas::ros2::rmw::{subscriber_qos, EntityKind, RmwKey, RmwToken};
    use zenoh_ext::{AdvancedSubscriberBuilderExt as _, HistoryConfig};
    let defs = crate::ros2::Definitions::new(sh.cfg.ros2.msg_path.clone());
    let zid = session.zid().to_string();
    let mut kept = Vec::new();
    let mut seen = HashSet::new();
    let mut entity_id = 1u64;
    while let Ok(Some(found)) = rx.recv() {
        // (data key, ROS topic, type, hash, reliable, transient local, depth, rmw token to declare)
        let (key, topic, ty, hash, (reliable, transient, depth), token) = match found {
            Found::Rmw { source, token } => {
                let src = &sh.cfg.ros2.source[source];
                if token.kind != EntityKind::Publisher
                    || token.domain != src.domain
                    || !crate::ros2::wanted(&src.topics, &token.topic)
                {
                    continue;
                }
                let qos = crate::ros2::parse_rmw_qos(&token.qos);
                let key = RmwKey {
                    domain: token.domain,
                    topic: token.topic.clone(),
                    ty: token.ty.clone(),
                    hash: token.hash.clone(),
                }
                .to_key();
                let sub_token = RmwToken {
                    kind: EntityKind::Subscriber,
                    qos: subscriber_qos(qos.1, qos.2.max(1)),
                    ..token.clone()
                };
                (key, token.topic, token.ty, Some(token.hash), qos, Some(sub_token))
            }
            Found::Bridge { source, token } => {
                let src = &sh.cfg.ros2.source[source];
                let ns = src.namespace.trim_matches('/');
                let rest = if ns.is_empty() {
                    Some(token.key.as_str())
                } else {
                    token.key.strip_prefix(ns).and_then(|r| r.strip_prefix('/'))
                };
                let Some(rest) = rest else { continue };
                let topic = format!("/{rest}");
                if !crate::ros2::wanted(&src.topics, &topic) {
                    continue;
                }
                let qos = crate::ros2::parse_bridge_qos(&token.qos, &topic);
                let hash = donkit_schemas::ros2::msgdef::type_hash(&token.ty).map(str::to_owned);
                (token.key.clone(), topic, token.ty, hash, qos, None)
            }
        };
        if !seen.insert(key.clone()) {
            continue;
        }
        let definition = match defs.get(&ty) {
            Ok(d) => d,
            Err(reason) => {
                sh.note_ros2_problem(&topic, "no_definition", &reason.to_string());
                continue;
            }
        };
        let type_hash = hash
            .filter(|h| h.starts_with("RIHS01_"))
            .or_else(|| donkit_schemas::ros2::msgdef::type_hash(&ty).map(str::to_owned));
        let channel = Arc::new(Ros2Channel {
            ty: ty.clone(),
            definition: definition.to_string(),
            type_hash,
            qos_yaml: crate::ros2::qos_yaml(reliable, transient, depth),
        });
        let sh2 = Arc::clone(sh);
        let t2 = topic.clone();
        let sub = session
            .declare_subscriber(&key)
            .history(HistoryConfig::default().detect_late_publishers())
            .callback(move |sample: zenoh::sample::Sample| {
                let f = zenoh::sample::SampleFields::from(sample);
                let att = f.attachment.as_ref().map(|a| a.to_bytes().into_owned());
                sh2.on_ros2_sample(&t2, &channel, payload_bytes(f.payload), att.as_deref());
            })
            .wait();
        match sub {
            Ok(s) => kept.push(Kept::Subscriber(s)),
            Err(e) => {
                sh.note_ros2_problem(&topic, "subscribe", &e.to_string());
                continue;
            }
        }
        tracing::info!(topic, ty, key, "recording ROS 2 topic");
        if let Some(tok) = token {
            match session.liveliness().declare_token(tok.to_key(&zid, "donkit_recorder", entity_id)).wait() {
                Ok(t) => kept.push(Kept::Token(t)),
                Err(e) => sh.note_ros2_problem(&topic, "token", &e.to_string()),
            }
            entity_id += 1;
        }
    }
    kept
}
