//! What the cell's access-control policy refused, counted for the status.
//!
//! Zenoh applies the policy (`access_control` in the zenoh config) in its
//! routing, before the recorder's callbacks see anything, and does not tell
//! the application who sent what. It does count what it drops: with its
//! `stats` feature the metrics of the admin space carry
//! `…_network_message_dropped_payload_count{…, reason="access-control"}`.
//! When the config turns access control on, the recorder turns its admin
//! space on too (readable; the policy's default `deny` keeps it from other
//! nodes) and reads those counters from its own session at every status
//! tick: ingress drops by the sender's certificate name and message kind
//! (`put`, `query`, …). A refusal at the link (no certificate, another CA's) never
//! becomes a transport and is not counted here: zenoh logs it.

use std::collections::BTreeMap;
use std::time::Duration;
use zenoh::Wait;

/// Turn the admin space on (read-only) when the config's access control is
/// on, so that [`denied`] can read its counters.
pub(super) fn enable_counters(config: &mut zenoh::Config) -> Result<bool, String> {
    let on = config.get_json("access_control/enabled").is_ok_and(|v| v.trim() == "true");
    if on {
        for (key, value) in [
            ("adminspace/enabled", "true"),
            ("adminspace/permissions/read", "true"),
            ("adminspace/permissions/write", "false"),
        ] {
            config.insert_json5(key, value).map_err(|e| format!("{key}: {e}"))?;
        }
    }
    Ok(on)
}

/// Messages the access-control policy dropped on their way in: by the
/// sender's identity (its certificate's common name, or `zid:<id>` without
/// one), then by message kind; `None` if the admin space did not answer.
pub(super) fn denied(session: &zenoh::Session) -> Option<Denied> {
    let selector = format!(
        "@/{}/*/metrics?per_key=false;per_link=false;compression=false;descriptors=false;disconnected=true",
        session.zid()
    );
    let replies = session.get(selector).timeout(Duration::from_secs(1)).wait().ok()?;
    let reply = replies.recv().ok()?;
    let text = String::from_utf8(reply.result().ok()?.payload().to_bytes().into_owned()).ok()?;
    Some(parse(&text))
}

/// Identity → message kind → messages dropped.
pub type Denied = BTreeMap<String, BTreeMap<String, u64>>;

fn label<'a>(labels: &'a str, name: &str) -> &'a str {
    let key = format!("{name}=\"");
    labels.split(',').find_map(|l| l.trim().strip_prefix(key.as_str())).and_then(|v| v.strip_suffix('"')).unwrap_or("")
}

/// The `zenoh_rx_network_message_dropped_payload…_count{…reason="access-control"…} N`
/// series, one per transport (a closed transport's may be listed twice, as
/// connected and as disconnected: the larger count is kept), summed by the
/// remote's identity and the `message` label.
fn parse(metrics: &str) -> Denied {
    let mut per_transport: BTreeMap<(String, String, String, String), u64> = BTreeMap::new();
    for line in metrics.lines() {
        let Some((name, rest)) = line.split_once('{') else { continue };
        if !(name.contains("rx_network_message_dropped_payload") && name.ends_with("_count")) {
            continue;
        }
        let Some((labels, value)) = rest.rsplit_once('}') else { continue };
        if label(labels, "reason") != "access-control" {
            continue;
        }
        // Series without a remote are the totals over every transport.
        if label(labels, "remote_zid").is_empty() {
            continue;
        }
        let cn = label(labels, "remote_cn");
        let who = if cn.is_empty() { format!("zid:{}", label(labels, "remote_zid")) } else { cn.to_owned() };
        let key = (
            who,
            label(labels, "remote_zid").to_owned(),
            label(labels, "priority").to_owned(),
            label(labels, "message").to_owned(),
        );
        let n = value.split_whitespace().next().and_then(|v| v.parse::<f64>().ok()).unwrap_or(0.0);
        #[allow(clippy::cast_possible_truncation, clippy::cast_sign_loss, reason = "a counter: whole and ≥ 0")]
        let n = n as u64;
        let e = per_transport.entry(key).or_insert(0);
        *e = (*e).max(n);
    }
    let mut out = Denied::new();
    for ((who, _, _, message), n) in per_transport {
        if n > 0 {
            *out.entry(who).or_default().entry(message).or_insert(0) += n;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn access_control_drops_are_summed_by_identity_and_message_kind() {
        let l = |cn: &str, zid: &str, msg: &str, reason: &str, disc: &str| {
            format!(
                "remote_zid=\"{zid}\",priority=\"data\",message=\"{msg}\",reason=\"{reason}\",remote_cn=\"{cn}\",disconnected=\"{disc}\""
            )
        };
        let rx = "zenoh_rx_network_message_dropped_payload_per_transport_bytes";
        let text = [
            "# TYPE x histogram".to_owned(),
            format!("{rx}_count{{{}}} 40", l("intruder", "a", "put", "access-control", "false")),
            format!("{rx}_count{{{}}} 40", l("intruder", "a", "put", "access-control", "true")),
            format!("{rx}_count{{{}}} 2", l("intruder", "b", "put", "access-control", "true")),
            format!("{rx}_count{{{}}} 3", l("intruder", "a", "query", "access-control", "false")),
            format!("{rx}_count{{{}}} 7", l("", "c", "query", "access-control", "false")),
            format!("{rx}_count{{{}}} 5", l("monitor", "d", "put", "low-pass", "false")),
            format!("{rx}_count{{{}}} 52", l("", "", "put", "access-control", "false")),
            format!(
                "zenoh_tx_network_message_dropped_payload_per_transport_bytes_count{{{}}} 9",
                l("monitor", "d", "put", "access-control", "false")
            ),
            format!("{rx}_sum{{{}}} 900.0", l("monitor", "d", "put", "access-control", "false")),
            "# EOF".to_owned(),
        ]
        .join("\n");
        let m = parse(&text);
        let want = |v: &[(&str, u64)]| v.iter().map(|(k, n)| ((*k).to_owned(), *n)).collect::<BTreeMap<_, _>>();
        assert_eq!(m.len(), 2, "{m:?}");
        assert_eq!(m["intruder"], want(&[("put", 42), ("query", 3)]));
        assert_eq!(m["zid:c"], want(&[("query", 7)]));
    }
}
