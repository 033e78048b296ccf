//! A mission as a self-contained scenario folder, and the campaign's case list.
//!
//! `cases/NNNN/` holds `scenario.toml` (the base scenario with the mission's keys set),
//! `map.json` and `mission.json` (the generator's draw). The base is edited as a TOML
//! table, so keys this tool does not know (new controller features) pass through
//! unchanged. The case list is `cases.txt` (`index<TAB>scenario`, one line per case,
//! for `cut -f1 | xargs`, GNU parallel or a scheduler's array index) and `cases.json`.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, anyhow, bail};
use serde::{Deserialize, Serialize};
use toml::{Table, Value};

use crate::generator::{GenConfig, Mission};

/// One line of `cases.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CaseEntry {
    /// Index in the campaign.
    pub index: usize,
    /// Case folder, relative to the campaign folder.
    pub dir: String,
    /// `run.seed` of the mission.
    pub run_seed: u64,
    /// Start position, m.
    pub start: [f64; 3],
    /// Target position, m.
    pub target: [f64; 3],
    /// Boxes in the map.
    pub boxes: usize,
    /// Wind force, N.
    pub wind: [f64; 3],
}

/// Folder of case `index` under the campaign folder.
pub fn case_dir(campaign: &Path, index: usize) -> PathBuf {
    campaign.join("cases").join(format!("{index:04}"))
}

fn table<'a>(t: &'a mut Table, key: &str) -> Result<&'a mut Table> {
    t.entry(key.to_string())
        .or_insert_with(|| Value::Table(Table::new()))
        .as_table_mut()
        .ok_or_else(|| anyhow!("base scenario: `{key}` is not a table"))
}

fn indices(t: &Table, section: &str, key: &str, default: [i64; 3]) -> Result<Vec<usize>> {
    let v = t
        .get(section)
        .and_then(|s| key.split('.').try_fold(s, |v, k| v.get(k)));
    let Some(v) = v else {
        return Ok(default.iter().map(|&i| i as usize).collect());
    };
    let arr = v
        .as_array()
        .ok_or_else(|| anyhow!("base scenario: `{section}.{key}` = {v}: not a list"))?;
    arr.iter()
        .map(|x| {
            x.as_integer()
                .filter(|i| (0..64).contains(i))
                .map(|i| i as usize)
                .ok_or_else(|| anyhow!("base scenario: `{section}.{key}` entry {x}: not an index"))
        })
        .collect()
}

/// Sets `t[key][idx[d]] = vals[d]` in an existing numeric list.
fn set_entries(t: &mut Table, key: &str, field: &str, idx: &[usize], vals: [f64; 3]) -> Result<()> {
    let Some(v) = t.get_mut(key) else {
        return Ok(());
    };
    let arr = v
        .as_array_mut()
        .ok_or_else(|| anyhow!("base scenario: `{field}` is not a list"))?;
    for (d, &i) in idx.iter().enumerate().take(3) {
        let slot = arr
            .get_mut(i)
            .ok_or_else(|| anyhow!("base scenario: `{field}` has no entry {i}"))?;
        *slot = Value::Float(vals[d]);
    }
    Ok(())
}

/// The base scenario with mission `m`'s keys set: duration, seed, arrival expected,
/// start (`plant.x0` at `sensor.position_indices`), target (`controller.target` at
/// `controller.avoidance.outputs`), the map, state bounds and linearisation point
/// moved into the map, wind and measurement noise.
pub fn mission_scenario(base: &Table, base_dir: &Path, m: &Mission) -> Result<Table> {
    let mut s = base.clone();
    let pos = indices(&s, "sensor", "position_indices", [0, 1, 2])?;
    let outs = indices(&s, "controller", "avoidance.outputs", [0, 1, 2])?;
    if pos.len() < 3 || outs.len() < 3 {
        bail!(
            "base scenario: sensor.position_indices and controller.avoidance.outputs need 3 entries"
        );
    }
    let run = table(&mut s, "run")?;
    run.insert("duration_s".into(), Value::Float(m.duration_s));
    run.insert("seed".into(), Value::Integer(m.run_seed as i64));
    run.insert("expect_arrival".into(), Value::Boolean(true));
    run.remove("output_dir");
    let plant = table(&mut s, "plant")?;
    if !plant.contains_key("x0") {
        bail!("base scenario: `plant.x0` is required");
    }
    set_entries(plant, "x0", "plant.x0", &pos, m.start)?;
    let noise = table(plant, "noise")?;
    if m.wind != [0.0; 3] {
        noise.insert(
            "wind".into(),
            Value::Array(m.wind.iter().map(|&w| Value::Float(w)).collect()),
        );
    }
    if m.measurement_std > 0.0 {
        noise.insert(
            "measurement_std".into(),
            Value::Array(vec![Value::Float(m.measurement_std)]),
        );
    }
    if noise.is_empty() {
        plant.remove("noise");
    }
    let ctrl = table(&mut s, "controller")?;
    set_entries(ctrl, "target", "controller.target", &outs, m.target)?;
    let b = m.map.bounds;
    set_entries(ctrl, "x_min", "controller.x_min", &pos, b.min)?;
    set_entries(ctrl, "x_max", "controller.x_max", &pos, b.max)?;
    let mid = [0, 1, 2].map(|d| 0.5 * (b.min[d] + b.max[d]));
    if let Some(lin) = ctrl.get_mut("linearization").and_then(Value::as_table_mut) {
        set_entries(lin, "x", "controller.linearization.x", &pos, mid)?;
    }
    if let Some(inv) = ctrl.get_mut("invariant_set").and_then(Value::as_table_mut)
        && let Some(dir) = inv.get("cache_dir").and_then(Value::as_str)
        && Path::new(dir).is_relative()
    {
        let abs = base_dir.join(dir).to_string_lossy().into_owned();
        inv.insert("cache_dir".into(), Value::String(abs));
    }
    let sensor = table(&mut s, "sensor")?;
    sensor.insert("map".into(), Value::String("map.json".into()));
    Ok(s)
}

/// Writes case `m` into its folder under `campaign`; returns its `cases.json` entry.
pub fn write_case(
    campaign: &Path,
    base: &Table,
    base_dir: &Path,
    m: &Mission,
) -> Result<CaseEntry> {
    let dir = case_dir(campaign, m.index);
    std::fs::create_dir_all(&dir).with_context(|| format!("create {}", dir.display()))?;
    let sc = mission_scenario(base, base_dir, m)?;
    let header = format!(
        "# Campaign mission {} (generated; the base scenario with the mission's keys set).\n",
        m.index
    );
    write(
        &dir.join("scenario.toml"),
        &(header + &toml::to_string(&sc)?),
    )?;
    write(
        &dir.join("map.json"),
        &serde_json::to_string_pretty(&m.map)?,
    )?;
    write(&dir.join("mission.json"), &serde_json::to_string_pretty(m)?)?;
    Ok(CaseEntry {
        index: m.index,
        dir: format!("cases/{:04}", m.index),
        run_seed: m.run_seed,
        start: m.start,
        target: m.target,
        boxes: m.map.obstacles.len(),
        wind: m.wind,
    })
}

fn write(path: &Path, text: &str) -> Result<()> {
    std::fs::write(path, text).with_context(|| format!("write {}", path.display()))
}

/// Reads the base scenario as a TOML table.
pub fn read_base(path: &Path) -> Result<Table> {
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("read base scenario {}", path.display()))?;
    toml::from_str(&text).with_context(|| format!("parse base scenario {}", path.display()))
}

/// Generates every case of `cfg` from `base` into `campaign`: the case folders,
/// `cases.txt`, `cases.json`, `generator.json` and a copy of the base (`base.toml`).
pub fn generate_all(campaign: &Path, base_path: &Path, cfg: &GenConfig) -> Result<Vec<CaseEntry>> {
    cfg.validate().map_err(|e| anyhow!("generator: {e}"))?;
    let base = read_base(base_path)?;
    let base_dir = base_path
        .parent()
        .map(Path::to_path_buf)
        .unwrap_or_else(|| PathBuf::from("."));
    let base_dir = std::fs::canonicalize(&base_dir).unwrap_or(base_dir);
    std::fs::create_dir_all(campaign).with_context(|| format!("create {}", campaign.display()))?;
    let mut cases = Vec::with_capacity(cfg.n);
    let mut list = String::new();
    for i in 0..cfg.n {
        let e = write_case(
            campaign,
            &base,
            &base_dir,
            &crate::generator::generate(cfg, i),
        )?;
        list.push_str(&format!("{}\t{}/scenario.toml\n", e.index, e.dir));
        cases.push(e);
    }
    write(&campaign.join("cases.txt"), &list)?;
    write(
        &campaign.join("cases.json"),
        &serde_json::to_string_pretty(&cases)?,
    )?;
    write(
        &campaign.join("generator.json"),
        &serde_json::to_string_pretty(cfg)?,
    )?;
    let base_text = std::fs::read_to_string(base_path)?;
    write(&campaign.join("base.toml"), &base_text)?;
    Ok(cases)
}

/// Reads `cases.json` of a generated campaign.
pub fn read_cases(campaign: &Path) -> Result<Vec<CaseEntry>> {
    let p = campaign.join("cases.json");
    let text = std::fs::read_to_string(&p)
        .with_context(|| format!("read {} (run `generate` first)", p.display()))?;
    serde_json::from_str(&text).with_context(|| format!("parse {}", p.display()))
}
