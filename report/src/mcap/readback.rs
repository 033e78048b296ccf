//! Reading a `run.mcap` back: per topic its schema, encodings, message count and
//! whether its log times never decrease; every message must be JSON. Used by the tests
//! and by anyone checking a file without a viewer.

use std::collections::BTreeMap;
use std::path::Path;

use anyhow::{Context, Result, bail};

/// What one topic of the file holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TopicStats {
    /// Schema name (`foxglove.SceneUpdate`, `tmpc.State`, …).
    pub schema: String,
    /// Schema encoding (`jsonschema`).
    pub schema_encoding: String,
    /// Message encoding (`json`).
    pub message_encoding: String,
    /// Messages read.
    pub count: u64,
    /// Log times never decrease.
    pub monotonic: bool,
    /// First and last log time, ns.
    pub first_ns: u64,
    /// Last log time, ns.
    pub last_ns: u64,
}

/// The topics of the MCAP file at `path` (channels without messages included). Fails
/// on a file that does not parse, a message that is not JSON, or a summary whose
/// message count differs from the messages read.
pub fn read_topics(path: &Path) -> Result<BTreeMap<String, TopicStats>> {
    let bytes = std::fs::read(path).with_context(|| format!("read {}", path.display()))?;
    let mut topics: BTreeMap<String, TopicStats> = BTreeMap::new();
    let summary =
        ::mcap::Summary::read(&bytes).with_context(|| format!("{}: summary", path.display()))?;
    if let Some(s) = &summary {
        for c in s.channels.values() {
            topics.insert(c.topic.clone(), stats_of(c));
        }
    }
    let mut total = 0u64;
    for m in ::mcap::MessageStream::new(&bytes)
        .with_context(|| format!("{}: not an MCAP file", path.display()))?
    {
        let m = m.with_context(|| format!("{}: message {total}", path.display()))?;
        if let Err(e) = serde_json::from_slice::<serde_json::Value>(&m.data) {
            bail!(
                "{}: a message on {} is not JSON: {e}",
                path.display(),
                m.channel.topic
            );
        }
        let t = topics
            .entry(m.channel.topic.clone())
            .or_insert_with(|| stats_of(&m.channel));
        if t.count == 0 {
            t.first_ns = m.log_time;
        } else if m.log_time < t.last_ns {
            t.monotonic = false;
        }
        t.last_ns = m.log_time;
        t.count += 1;
        total += 1;
    }
    if let Some(stats) = summary.as_ref().and_then(|s| s.stats.as_ref())
        && stats.message_count != total
    {
        bail!(
            "{}: the summary counts {} messages, the file holds {total}",
            path.display(),
            stats.message_count
        );
    }
    Ok(topics)
}

fn stats_of(c: &::mcap::Channel<'_>) -> TopicStats {
    TopicStats {
        schema: c
            .schema
            .as_ref()
            .map(|s| s.name.clone())
            .unwrap_or_default(),
        schema_encoding: c
            .schema
            .as_ref()
            .map(|s| s.encoding.clone())
            .unwrap_or_default(),
        message_encoding: c.message_encoding.clone(),
        count: 0,
        monotonic: true,
        first_ns: 0,
        last_ns: 0,
    }
}
