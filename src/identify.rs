//! `camless identify`: the paper's parameter identification from bench data in CSV files, printed
//! as a complete parameter file (TOML); or, with `--synthesize DIR`, example data made by the
//! simulator. The method and the file formats are in docs/identification.md.
//!
//! All reading happens here; the fits are `camless_physics::identify` and never see a file. Bad
//! input is reported with file, line, column, value and what was expected.

use crate::usage;
use anyhow::{bail, Context};
use camless_physics::identify::{
    self, CircuitSample, ForceSample, IdentifyError, NoiseLevels, PositionSample, SpringSample,
    SynthesisPlan,
};
use camless_physics::ActuatorParams;
use std::fmt::Write as _;
use std::io::Write;
use std::path::{Path, PathBuf};

/// Flags of `camless identify`.
#[derive(clap::Args, Debug)]
pub struct IdentifyArgs {
    /// Steady-state force curves, CSV with columns gap_m, current_a, force_n.
    #[arg(long, value_name = "FILE.csv", required_unless_present = "synthesize")]
    force: Option<PathBuf>,
    /// Free oscillation with the coils off, CSV with columns time_s, position_m.
    #[arg(long, value_name = "FILE.csv", required_unless_present = "synthesize")]
    oscillation: Option<PathBuf>,
    /// Blocked-armature voltage steps, CSV with columns time_s, gap_m, voltage_v, current_a.
    #[arg(long, value_name = "FILE.csv", required_unless_present = "synthesize")]
    circuit: Option<PathBuf>,
    /// Stiffness k_s of each spring [N/m], measured statically.
    #[arg(
        long,
        value_name = "N_PER_M",
        conflicts_with = "spring",
        allow_negative_numbers = true,
        required_unless_present_any = ["spring", "synthesize"]
    )]
    spring_n_per_m: Option<f64>,
    /// Static spring measurement, CSV with columns compression_m, force_n: k_s is the slope.
    #[arg(long, value_name = "FILE.csv")]
    spring: Option<PathBuf>,
    /// Parameter file (TOML) for what these experiments cannot identify (half travel,
    /// restitution, driver) and, with --synthesize, the actuator the data come from.
    /// Default: the nominal set.
    #[arg(long, value_name = "FILE.toml")]
    base: Option<PathBuf>,
    /// Write example data (force.csv, spring.csv, oscillation.csv, circuit.csv) into DIR
    /// instead of identifying.
    #[arg(
        long,
        value_name = "DIR",
        conflicts_with_all = ["force", "oscillation", "circuit", "spring", "spring_n_per_m"]
    )]
    synthesize: Option<PathBuf>,
    /// Seed of the synthetic measurement noise [default: 1].
    #[arg(long, requires = "synthesize")]
    seed: Option<u64>,
    /// Factor on the realistic noise levels of the synthetic data, 0 for exact data [default: 1].
    #[arg(
        long,
        value_name = "X",
        requires = "synthesize",
        allow_negative_numbers = true
    )]
    noise_scale: Option<f64>,
}

/// Runs the identification and prints the parameters as TOML.
pub fn run(args: &IdentifyArgs) -> anyhow::Result<()> {
    let base = match &args.base {
        Some(path) => crate::params::read_file(path)?,
        None => ActuatorParams::default(),
    };
    if let Some(dir) = &args.synthesize {
        return synthesize(args, &base, dir);
    }
    // clap waives `requires` when the required flag conflicts with a present one.
    if args.seed.is_some() || args.noise_scale.is_some() {
        usage!("--seed and --noise-scale only apply to --synthesize DIR");
    }
    let (Some(force_path), Some(osc_path), Some(circuit_path)) =
        (&args.force, &args.oscillation, &args.circuit)
    else {
        usage!("--force, --oscillation and --circuit are all needed (or --synthesize DIR)");
    };
    if let Some(k) = args.spring_n_per_m {
        if !(k.is_finite() && k > 0.0) {
            usage!("--spring-n-per-m must be a stiffness > 0 N/m, got {k}");
        }
    }
    // Read everything first: a bad file is reported before any fitting.
    let force = Table::read(force_path, &FORCE)?;
    let oscillation = Table::read(osc_path, &OSCILLATION)?;
    let circuit = Table::read(circuit_path, &CIRCUIT)?;
    let spring = args
        .spring
        .as_deref()
        .map(|p| Table::read(p, &SPRING))
        .transpose()?;

    let mut spring_note = String::new();
    let (ks, spring_source) = match (&spring, args.spring_n_per_m) {
        (None, None) => {
            usage!("give the spring stiffness: --spring-n-per-m N (each spring, N/m) or --spring FILE.csv")
        }
        (Some(t), _) => {
            let samples: Vec<SpringSample> = t
                .rows
                .iter()
                .map(|r| SpringSample {
                    compression_m: r[0],
                    force_n: r[1],
                })
                .collect();
            let fit = identify::identify_spring(&samples).map_err(|e| t.error(e))?;
            writeln!(
                spring_note,
                "# spring:      {} (preload {:.1} N, residual {:.2} N rms)",
                t.path.display(),
                fit.preload_n,
                fit.rms_residual_n
            )?;
            (fit.spring_n_per_m, format!("slope of {}", t.path.display()))
        }
        (None, Some(k)) => {
            writeln!(spring_note, "# spring:      --spring-n-per-m {k}")?;
            (k, "--spring-n-per-m".to_string())
        }
    };
    let force_samples: Vec<ForceSample> = force
        .rows
        .iter()
        .map(|r| ForceSample {
            gap_m: r[0],
            current_a: r[1],
            force_n: r[2],
        })
        .collect();
    let osc_samples: Vec<PositionSample> = oscillation
        .rows
        .iter()
        .map(|r| PositionSample {
            time_s: r[0],
            position_m: r[1],
        })
        .collect();
    let circuit_samples: Vec<CircuitSample> = circuit
        .rows
        .iter()
        .map(|r| CircuitSample {
            time_s: r[0],
            gap_m: r[1],
            voltage_v: r[2],
            current_a: r[3],
        })
        .collect();
    let force_fit = identify::identify_force(&force_samples).map_err(|e| force.error(e))?;
    let mech = identify::identify_mechanics(&osc_samples, ks).map_err(|e| oscillation.error(e))?;
    let circuit_fit =
        identify::identify_circuit(&circuit_samples, &force_fit).map_err(|e| circuit.error(e))?;
    let params =
        identify::assemble(&base, ks, &force_fit, &mech, &circuit_fit).with_context(|| {
            format!(
                "combining the fits (k_s = {ks} N/m; the mass scales with it: m = 2 k_s / omega^2)"
            )
        })?;
    let params = rounded(&params);

    let base_name = args
        .base
        .as_ref()
        .map_or("the nominal set".to_string(), |p| p.display().to_string());
    let mut head = String::new();
    writeln!(
        head,
        "# Actuator parameters identified by `camless identify`."
    )?;
    writeln!(
        head,
        "# force:       {} ({} rows, {} gaps, saturation seen at {})",
        force.path.display(),
        force.rows.len(),
        force_fit.gaps.len(),
        force_fit
            .gaps
            .iter()
            .filter(|g| g.saturation_current_a.is_some())
            .count()
    )?;
    writeln!(
        head,
        "# oscillation: {} ({} rows, position residual {:.2} um rms, {:.2} Hz)",
        oscillation.path.display(),
        oscillation.rows.len(),
        mech.rms_residual_m * 1e6,
        mech.natural_frequency_hz
    )?;
    let worst = circuit_fit
        .records
        .iter()
        .max_by(|a, b| a.rms_residual_a.total_cmp(&b.rms_residual_a));
    writeln!(
        head,
        "# circuit:     {} ({} rows, {} blocked-armature steps)",
        circuit.path.display(),
        circuit.rows.len(),
        circuit_fit.records.len(),
    )?;
    if let Some(w) = worst {
        writeln!(
            head,
            "#              worst current residual {:.1} mA rms ({:.2} % of its peak {:.2} A, gap {:.3} mm)",
            w.rms_residual_a * 1e3,
            100.0 * w.rms_residual_a / w.peak_current_a,
            w.peak_current_a,
            w.gap_m * 1e3
        )?;
    }
    head.push_str(&spring_note);
    writeln!(
        head,
        "# Not identifiable from these experiments, taken from {base_name}: \
         mechanical.half_travel_m, mechanical.restitution, [driver]."
    )?;
    let notes: Vec<String> = force_fit
        .notes
        .iter()
        .chain(&mech.notes)
        .chain(&circuit_fit.notes)
        .cloned()
        .collect();
    for n in notes {
        writeln!(head, "# note: {n}")?;
    }
    let body = annotate(&params.to_toml_string(), &base_name, &spring_source);
    let mut out = std::io::stdout().lock();
    write!(out, "{head}\n{body}")?;
    out.flush()?;
    Ok(())
}

/// Marks the lines of the parameter TOML that were not identified.
fn annotate(toml: &str, base_name: &str, spring_source: &str) -> String {
    let mut out = String::new();
    let mut section = "";
    for line in toml.lines() {
        let key = line.split('=').next().unwrap_or("").trim();
        let comment = if line.starts_with('[') {
            section = line.trim();
            (section == "[driver]").then(|| format!("not identified: from {base_name}"))
        } else {
            match (section, key) {
                ("[mechanical]", "half_travel_m" | "restitution") => {
                    Some(format!("not identified: from {base_name}"))
                }
                ("[mechanical]", "spring_n_per_m") => {
                    Some(format!("measured statically: {spring_source}"))
                }
                _ => None,
            }
        };
        match comment {
            Some(c) => {
                let _ = writeln!(out, "{line}  # {c}");
            }
            None => {
                let _ = writeln!(out, "{line}");
            }
        }
    }
    out
}

/// The identified values to 6 significant digits (they are not known better), if the rounded
/// set is still valid.
fn rounded(p: &ActuatorParams) -> ActuatorParams {
    let r = |v: f64| -> f64 { format!("{v:.5e}").parse().unwrap_or(v) };
    let mut q = *p;
    let m = &mut q.mechanical;
    for v in [
        &mut m.mass_kg,
        &mut m.spring_n_per_m,
        &mut m.damping_n_s_per_m,
        &mut m.friction_n,
    ] {
        *v = r(*v);
    }
    let g = &mut q.magnet;
    for v in [
        &mut g.resistance_ohm,
        &mut g.k1_h_m,
        &mut g.k2_m,
        &mut g.k3_h,
        &mut g.k6_a,
        &mut g.k7_a_per_m,
        &mut g.force_max_at_seat_n,
        &mut g.force_max_gap_m,
        &mut g.chi2_min_at_seat_h,
        &mut g.chi2_min_gap_m,
        &mut g.chi2_decay_per_a,
    ] {
        *v = r(*v);
    }
    if q.validate().is_ok() {
        q
    } else {
        *p
    }
}

/// The expected columns of one CSV file: name and what it holds (for messages).
struct Layout {
    what: &'static str,
    columns: &'static [(&'static str, &'static str)],
}

const FORCE: Layout = Layout {
    what: "force data",
    columns: &[
        ("gap_m", "the air gap in metres"),
        ("current_a", "the coil current in amperes"),
        ("force_n", "the magnetic force in newtons"),
    ],
};
const OSCILLATION: Layout = Layout {
    what: "oscillation record",
    columns: &[
        ("time_s", "the time in seconds"),
        ("position_m", "the armature position in metres"),
    ],
};
const CIRCUIT: Layout = Layout {
    what: "circuit record",
    columns: &[
        ("time_s", "the time in seconds"),
        ("gap_m", "the blocked air gap in metres"),
        ("voltage_v", "the coil voltage in volts"),
        ("current_a", "the coil current in amperes"),
    ],
};
const SPRING: Layout = Layout {
    what: "spring data",
    columns: &[
        ("compression_m", "the spring compression in metres"),
        ("force_n", "the spring force in newtons"),
    ],
};

/// One CSV file read into rows of the layout's columns (in the layout's order).
struct Table {
    path: PathBuf,
    rows: Vec<Vec<f64>>,
    /// File line of each row.
    lines: Vec<u64>,
}

impl Table {
    /// Reads `path`: a header naming the columns (any order, extra columns ignored, `#` lines
    /// are comments), then one finite number per column and row.
    fn read(path: &Path, layout: &Layout) -> anyhow::Result<Table> {
        let file = std::fs::File::open(path)
            .with_context(|| format!("cannot open {} {}", layout.what, path.display()))?;
        let mut reader = csv::ReaderBuilder::new()
            .trim(csv::Trim::All)
            .comment(Some(b'#'))
            .from_reader(file);
        let headers = reader
            .headers()
            .with_context(|| format!("{}: cannot read the CSV header", path.display()))?
            .clone();
        let mut index = Vec::with_capacity(layout.columns.len());
        for (name, meaning) in layout.columns {
            match headers.iter().position(|h| h == *name) {
                Some(i) => index.push(i),
                None => bail!(
                    "{}: missing column `{name}` ({meaning}); the {} needs the columns {} and \
                     the header has {}",
                    path.display(),
                    layout.what,
                    layout
                        .columns
                        .iter()
                        .map(|c| c.0)
                        .collect::<Vec<_>>()
                        .join(", "),
                    if headers.is_empty() {
                        "none".to_string()
                    } else {
                        headers.iter().collect::<Vec<_>>().join(", ")
                    }
                ),
            }
        }
        let mut rows = Vec::new();
        let mut lines = Vec::new();
        for record in reader.records() {
            let record = record.map_err(|e| csv_error(path, &e))?;
            let line = record.position().map_or(0, |p| p.line());
            let mut row = Vec::with_capacity(index.len());
            for (&i, (name, meaning)) in index.iter().zip(layout.columns) {
                let text = record.get(i).unwrap_or("");
                let value: f64 = text.parse().map_err(|_| {
                    anyhow::anyhow!(
                        "{} line {line}, column `{name}`: `{text}` is not a number (expected {meaning})",
                        path.display()
                    )
                })?;
                if !value.is_finite() {
                    bail!(
                        "{} line {line}, column `{name}`: `{text}` is not a finite number (expected {meaning})",
                        path.display()
                    );
                }
                row.push(value);
            }
            rows.push(row);
            lines.push(line);
        }
        if rows.is_empty() {
            bail!("{}: no data rows after the header", path.display());
        }
        Ok(Table {
            path: path.to_path_buf(),
            rows,
            lines,
        })
    }

    /// An identification error on this file's data, with the file and the line it points at.
    fn error(&self, e: IdentifyError) -> anyhow::Error {
        let place = match e.sample().and_then(|(_, i)| self.lines.get(i)) {
            Some(line) => format!("{} (the sample is line {line})", self.path.display()),
            None => self.path.display().to_string(),
        };
        anyhow::Error::new(e).context(format!("identification from {place}"))
    }
}

fn csv_error(path: &Path, e: &csv::Error) -> anyhow::Error {
    match e.kind() {
        csv::ErrorKind::UnequalLengths {
            pos,
            expected_len,
            len,
        } => anyhow::anyhow!(
            "{} line {}: {len} fields, the header has {expected_len}",
            path.display(),
            pos.as_ref().map_or(0, |p| p.line())
        ),
        _ => anyhow::anyhow!("{}: {e}", path.display()),
    }
}

/// `--synthesize DIR`: the four data sets from the base parameters with realistic noise.
fn synthesize(args: &IdentifyArgs, base: &ActuatorParams, dir: &Path) -> anyhow::Result<()> {
    let k = args.noise_scale.unwrap_or(1.0);
    let seed = args.seed.unwrap_or(1);
    if !(k.is_finite() && (0.0..=100.0).contains(&k)) {
        usage!("--noise-scale must be in 0..=100, got {k}");
    }
    let plan = SynthesisPlan {
        noise: NoiseLevels::REALISTIC.scaled(k),
        ..SynthesisPlan::default()
    };
    let data = identify::synthesize(base, &plan, seed).context("synthesizing bench data")?;
    std::fs::create_dir_all(dir)
        .with_context(|| format!("cannot create directory {}", dir.display()))?;
    let files = [
        ("force.csv", write_csv(&dir.join("force.csv"), &data.force)?),
        (
            "spring.csv",
            write_csv(&dir.join("spring.csv"), &data.spring)?,
        ),
        (
            "oscillation.csv",
            write_csv(&dir.join("oscillation.csv"), &data.oscillation)?,
        ),
        (
            "circuit.csv",
            write_csv(&dir.join("circuit.csv"), &data.circuit)?,
        ),
    ];
    let mut out = std::io::stdout().lock();
    let source = args
        .base
        .as_ref()
        .map_or("the nominal parameters".to_string(), |p| {
            p.display().to_string()
        });
    writeln!(
        out,
        "synthetic bench data from {source}, seed {seed}, noise x{k}:"
    )?;
    for (name, rows) in files {
        writeln!(out, "  {} ({rows} rows)", dir.join(name).display())?;
    }
    let d = dir.display();
    writeln!(
        out,
        "identify with:\n  camless identify --force {d}/force.csv --oscillation {d}/oscillation.csv \
         --circuit {d}/circuit.csv --spring {d}/spring.csv"
    )?;
    Ok(())
}

fn write_csv<T: serde::Serialize>(path: &Path, rows: &[T]) -> anyhow::Result<usize> {
    let mut w = csv::Writer::from_path(path)
        .with_context(|| format!("cannot create {}", path.display()))?;
    for r in rows {
        w.serialize(r)
            .with_context(|| format!("cannot write {}", path.display()))?;
    }
    w.flush()
        .with_context(|| format!("cannot write {}", path.display()))?;
    Ok(rows.len())
}
