//! Wiring of the monitor: subscribers, the terminal, the poll loop.
//!
//! The loop polls its subscribers every `poll_ms` (no wake-up per message, so the
//! monitor costs the run a few system calls per poll, not one per step) and redraws at
//! most ten times a second. Telemetry comes with a buffer of
//! [`common::topics::TelemetryTopic`]'s size per subscriber: a realtime run's steps all
//! arrive, a lockstep run faster than real time is sampled and its gaps are counted.

use std::path::PathBuf;
use std::time::{Duration, Instant};

use anyhow::{Context, Result};
use common::scenario::Scenario;
use common::topics::{
    InputTopic, MAX_SUBSCRIBERS, Receiver, StateTopic, TelemetryTopic, create_node, node_alive,
    node_name,
};
use iceoryx2::prelude::*;
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};

use super::state::MonitorState;
use super::view::{Header, render};

/// What `controller monitor` was asked for.
#[derive(Debug, Clone)]
pub struct MonitorOptions {
    /// Service prefix of the run to watch.
    pub prefix: String,
    /// Scenario of the run: with it the true output error ‖y − y_t‖ is shown.
    pub scenario: Option<PathBuf>,
    /// Steps in the solve-time window.
    pub window: usize,
    /// Poll period of the subscribers, ms.
    pub poll_ms: u64,
    /// Quit after this many seconds (default: on `q`, Esc, Ctrl-C or SIGTERM).
    pub duration_s: Option<f64>,
}

/// The output map y = h(x, u) and the ports that feed it.
struct OutputFeed {
    model: Box<dyn models::Model>,
    state_rx: Receiver<StateTopic>,
    input_rx: Receiver<InputTopic>,
    u: Vec<f64>,
    y: Vec<f64>,
}

impl OutputFeed {
    fn open(node: &Node<ipc::Service>, prefix: &str, path: &PathBuf) -> Result<Self> {
        let sc = Scenario::load(path)?;
        let model = models::build_model(&sc.plant, false)?;
        Ok(OutputFeed {
            u: vec![0.0; model.nu()],
            y: vec![0.0; model.ny()],
            model,
            state_rx: Receiver::<StateTopic>::open(node, prefix)?,
            input_rx: Receiver::<InputTopic>::open(node, prefix)?,
        })
    }

    /// The output of the newest state, with the newest valid input (zero before any);
    /// a state or input failing its check is counted and not used.
    fn poll(&mut self, s: &mut MonitorState) -> Result<()> {
        self.input_rx.drain_events();
        self.state_rx.drain_events();
        if let Some(inp) = self.input_rx.latest()? {
            if inp.check(self.u.len()).is_ok() {
                self.u.copy_from_slice(inp.values());
            } else {
                s.rejected.inputs += 1;
            }
        }
        if let Some(st) = self.state_rx.latest()? {
            if st.check(self.model.nx()).is_ok() {
                self.model.output(st.values(), &self.u, &mut self.y);
                s.push_output(&self.y);
            } else {
                s.rejected.states += 1;
            }
        }
        Ok(())
    }
}

/// Restores the terminal when dropped, also on an error path.
struct TerminalGuard;
impl Drop for TerminalGuard {
    fn drop(&mut self) {
        ratatui::restore();
    }
}

/// Whether a pending key asks to quit; waits at most `timeout` for one.
fn quit_key(timeout: Duration) -> Result<bool> {
    if !event::poll(timeout).context("poll terminal events")? {
        return Ok(false);
    }
    if let Event::Key(k) = event::read().context("read terminal event")? {
        let ctrl_c = k.code == KeyCode::Char('c') && k.modifiers.contains(KeyModifiers::CONTROL);
        return Ok(k.kind == KeyEventKind::Press
            && (ctrl_c || matches!(k.code, KeyCode::Char('q') | KeyCode::Esc)));
    }
    Ok(false)
}

/// Runs the dashboard on the controlling terminal until quit.
pub fn run(o: &MonitorOptions) -> Result<()> {
    let name = format!("{}-{}", node_name("monitor", &o.prefix), std::process::id());
    let node = create_node(&name)?;
    let tel_rx = Receiver::<TelemetryTopic>::open(&node, &o.prefix).with_context(|| {
        format!(
            "subscribe to the telemetry of prefix `{}` (each topic admits {MAX_SUBSCRIBERS} subscribers)",
            o.prefix
        )
    })?;
    let mut feed = match &o.scenario {
        Some(p) => Some(
            OutputFeed::open(&node, &o.prefix, p)
                .with_context(|| format!("--scenario {}", p.display()))?,
        ),
        None => None,
    };
    let controller = node_name("controller", &o.prefix);
    let mut state = MonitorState::new(o.window);
    let mut header = Header {
        prefix: o.prefix.clone(),
        controller_alive: node_alive(&controller),
        idle_s: None,
    };
    let mut terminal = ratatui::try_init().context("open the terminal (a tty is needed)")?;
    let _guard = TerminalGuard;
    let start = Instant::now();
    let (mut last_msg, mut last_draw, mut last_list) = (None::<Instant>, None::<Instant>, start);
    let poll = Duration::from_millis(o.poll_ms.max(1));
    loop {
        tel_rx.drain_events();
        if tel_rx.for_each(|t| state.push(t))? > 0 {
            last_msg = Some(Instant::now());
        }
        if let Some(f) = feed.as_mut() {
            f.poll(&mut state)?;
        }
        let now = Instant::now();
        if now.duration_since(last_list) >= Duration::from_secs(1) {
            header.controller_alive = node_alive(&controller);
            last_list = now;
        }
        if last_draw.is_none_or(|d| now.duration_since(d) >= Duration::from_millis(100)) {
            header.idle_s = last_msg.map(|m| now.duration_since(m).as_secs_f64());
            terminal
                .draw(|f| render(f, &header, &mut state))
                .context("draw the dashboard")?;
            last_draw = Some(now);
        }
        let out_of_time = o
            .duration_s
            .is_some_and(|d| start.elapsed().as_secs_f64() >= d);
        if out_of_time || node.wait(Duration::ZERO).is_err() || quit_key(poll)? {
            break;
        }
    }
    Ok(())
}
