//! The dashboard's layout: one function from a [`MonitorState`] to a ratatui frame.
//!
//! It draws into any backend, so the tests render it on ratatui's `TestBackend` and
//! read the buffer; the terminal wiring only calls [`render`] on the real terminal.

use common::msg::InputStatus;
use ratatui::Frame;
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::text::Line;
use ratatui::widgets::{Block, Borders, Paragraph};

use super::state::MonitorState;

/// What the header says about the connection (the wiring knows it; the state does not).
#[derive(Debug, Clone, Default)]
pub struct Header {
    /// Service prefix of the run.
    pub prefix: String,
    /// Whether the controller's node (`controller@prefix`) is alive.
    pub controller_alive: bool,
    /// Seconds since the newest telemetry message, if any arrived.
    pub idle_s: Option<f64>,
}

fn vec_text(v: &[f64]) -> String {
    let parts: Vec<String> = v.iter().map(|x| format!("{x:.3}")).collect();
    format!("[{}]", parts.join(", "))
}

fn opt(v: Option<f64>, unit: &str) -> String {
    v.map_or_else(|| "—".to_string(), |x| format!("{x:.4}{unit}"))
}

fn status_lines(s: &MonitorState) -> Vec<Line<'static>> {
    let all = [
        InputStatus::Optimal,
        InputStatus::IterationLimit,
        InputStatus::DeadlineFallback,
        InputStatus::SafeStop,
    ];
    let mut lines: Vec<Line> = all
        .iter()
        .map(|st| {
            Line::from(format!(
                "{:<18}{:>10}",
                st.name(),
                s.status_counts[*st as usize]
            ))
        })
        .collect();
    lines.push(Line::from(format!(
        "{:<18}{:>10}",
        "received",
        s.received()
    )));
    lines.push(Line::from(format!(
        "{:<18}{:>10}",
        "missed (gaps)", s.missed
    )));
    lines
}

fn solve_lines(s: &mut MonitorState) -> Vec<Line<'static>> {
    let p = s.percentiles();
    vec![
        Line::from(format!("window {} of {} steps", p.n, s.window_capacity())),
        Line::from(format!("p50 {:>10.1} us", p.p50)),
        Line::from(format!("p90 {:>10.1} us", p.p90)),
        Line::from(format!("p99 {:>10.1} us", p.p99)),
        Line::from(format!("max {:>10.1} us", p.max)),
    ]
}

fn tracking_lines(s: &MonitorState) -> Vec<Line<'static>> {
    let (seq, ya, yt, nobs) = match &s.last {
        Some(t) => {
            let n = t.ny as usize;
            (
                t.seq.to_string(),
                vec_text(&t.y_a[..n]),
                vec_text(&t.target[..n]),
                t.n_obstacles.to_string(),
            )
        }
        None => ("—".into(), "—".into(), "—".into(), "—".into()),
    };
    vec![
        Line::from(format!("step        {seq}")),
        Line::from(format!("|y - y_t|   {}", opt(s.output_error, ""))),
        Line::from(format!("|y_a - y_t| {}", opt(s.offset_error(), ""))),
        Line::from(format!("y_a         {ya}")),
        Line::from(format!("y_t         {yt}")),
        Line::from(format!(
            "obstacles   {nobs} in view (max {})",
            s.max_obstacles
        )),
    ]
}

fn fallback_lines(s: &MonitorState) -> Vec<Line<'static>> {
    let r = &s.rejected;
    vec![
        Line::from(format!(
            "fallbacks {}  (deadline_fallback {}, safe_stop {})",
            s.fallbacks(),
            s.status_counts[InputStatus::DeadlineFallback as usize],
            s.status_counts[InputStatus::SafeStop as usize]
        )),
        Line::from(format!(
            "stale obstacle steps {}  slack steps {}  run restarts {}",
            s.stale_steps, s.slack_steps, s.restarts
        )),
        Line::from(format!(
            "rejected telemetry {}  (dimension {}, status {}, non-finite {})  states {}  inputs {}",
            r.telemetry(),
            r.dimension,
            r.status,
            r.non_finite,
            r.states,
            r.inputs
        )),
    ]
}

fn boxed(title: &str, lines: Vec<Line<'static>>) -> Paragraph<'static> {
    Paragraph::new(lines).block(
        Block::default()
            .borders(Borders::ALL)
            .title(format!(" {title} ")),
    )
}

/// Draws the dashboard into `area` of `frame`: header, step statuses, solve-time
/// percentiles, tracking (errors, y_a, obstacles in view) and fallbacks.
pub fn render_into(frame: &mut Frame, area: Rect, header: &Header, s: &mut MonitorState) {
    let rows = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(8),
        Constraint::Length(8),
        Constraint::Length(5),
        Constraint::Min(0),
    ])
    .split(area);
    let idle = header.idle_s.map_or_else(
        || "no telemetry yet".to_string(),
        |t| format!("last {t:.1} s ago"),
    );
    let alive = if header.controller_alive {
        "controller alive"
    } else {
        "controller not running"
    };
    frame.render_widget(
        Paragraph::new(format!(
            "tmpc monitor  prefix {}  {alive}  {idle}  (q quits)",
            header.prefix
        )),
        rows[0],
    );
    let top =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).split(rows[1]);
    frame.render_widget(boxed("step status", status_lines(s)), top[0]);
    frame.render_widget(boxed("solve time", solve_lines(s)), top[1]);
    frame.render_widget(boxed("tracking", tracking_lines(s)), rows[2]);
    frame.render_widget(boxed("fallbacks", fallback_lines(s)), rows[3]);
}

/// [`render_into`] over the whole frame.
pub fn render(frame: &mut Frame, header: &Header, s: &mut MonitorState) {
    let area = frame.area();
    render_into(frame, area, header, s);
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::msg::Telemetry;
    use ratatui::Terminal;
    use ratatui::backend::TestBackend;

    fn screen(header: &Header, s: &mut MonitorState) -> String {
        let mut term = Terminal::new(TestBackend::new(90, 30)).expect("test terminal");
        term.draw(|f| render(f, header, s)).expect("draw");
        let buf = term.backend().buffer();
        let mut out = String::new();
        for y in 0..buf.area.height {
            for x in 0..buf.area.width {
                out.push_str(buf[(x, y)].symbol());
            }
            out.push('\n');
        }
        out
    }

    #[test]
    fn dashboard_shows_counts_percentiles_tracking_and_fallbacks() {
        let mut s = MonitorState::new(1000);
        for k in 0..100u64 {
            let status = match k {
                0..=89 => InputStatus::Optimal,
                90..=96 => InputStatus::IterationLimit,
                97..=98 => InputStatus::DeadlineFallback,
                _ => InputStatus::SafeStop,
            };
            let mut t = Telemetry {
                seq: k,
                solve_ns: (k + 1) * 10_000,
                status: status as u32,
                ny: 4,
                n_obstacles: (k % 4) as u32,
                ..Telemetry::default()
            };
            t.y_a[..4].copy_from_slice(&[1.0, 2.0, 3.0, 0.0]);
            t.target[..4].copy_from_slice(&[1.0, 2.0, 7.0, 0.0]);
            s.push(&t);
        }
        s.push_output(&[1.0, 2.0, 4.0, 0.0]);
        s.rejected.states = 2;
        let header = Header {
            prefix: "mon/test".into(),
            controller_alive: true,
            idle_s: Some(0.2),
        };
        let text = screen(&header, &mut s);
        for want in [
            "prefix mon/test",
            "controller alive",
            "optimal                   90",
            "iteration_limit            7",
            "deadline_fallback          2",
            "safe_stop                  1",
            "received                 100",
            "window 100 of 1000 steps",
            "p50      500.0 us",
            "p90      900.0 us",
            "p99      990.0 us",
            "max     1000.0 us",
            "|y - y_t|   3.0000",
            "|y_a - y_t| 4.0000",
            "y_a         [1.000, 2.000, 3.000, 0.000]",
            "obstacles   3 in view (max 3)",
            "fallbacks 3  (deadline_fallback 2, safe_stop 1)",
            "rejected telemetry 0  (dimension 0, status 0, non-finite 0)  states 2  inputs 0",
        ] {
            assert!(text.contains(want), "missing `{want}` in\n{text}");
        }
    }

    #[test]
    fn empty_dashboard_says_no_telemetry_yet() {
        let mut s = MonitorState::new(10);
        let text = screen(&Header::default(), &mut s);
        assert!(text.contains("no telemetry yet"), "{text}");
        assert!(text.contains("controller not running"), "{text}");
        assert!(text.contains("received                   0"), "{text}");
    }
}
