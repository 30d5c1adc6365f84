//! Runs push episodes listed on stdin and prints one result line each, for cross-checking the
//! port against another implementation (such as Box2D's C++ built with `tests/oracle/driver.cpp`).
//!
//! Input lines: `mode r_x r_y t_r theta n_x n_y` (mode 3 or 4; theta is ignored by mode 3).
//! Output lines: `obj_x obj_y hand_x hand_y hand_angle n_steps`, the positions as `f32` with 9
//! significant digits, which round-trips every `f32`.
//!
//! `cargo run --release -p robopt-pushworld --example push_lines < inputs.txt`

use std::io::{self, BufRead, Write};

use robopt_pushworld::{push3, push4};

fn main() -> io::Result<()> {
    let stdout = io::stdout();
    let mut out = io::BufWriter::new(stdout.lock());
    for (line_number, line) in io::stdin().lock().lines().enumerate() {
        let line = line?;
        let fields: Result<Vec<f64>, _> = line.split_whitespace().map(str::parse::<f64>).collect();
        let fields = match fields {
            Ok(fields) if fields.len() == 7 => fields,
            _ => {
                eprintln!("push_lines: line {}: expected 7 numbers, got {line:?}", line_number + 1);
                std::process::exit(2);
            }
        };
        let noise = [fields[5], fields[6]];
        let episode = if fields[0] == 3.0 {
            push3([fields[1], fields[2], fields[3]], noise)
        } else {
            push4([fields[1], fields[2], fields[3], fields[4]], noise)
        };
        let [ox, oy] = episode.obj_final;
        let [hx, hy, ha] = episode.hand_final;
        writeln!(
            out,
            "{} {} {} {} {} {}",
            format_f32(ox),
            format_f32(oy),
            format_f32(hx),
            format_f32(hy),
            format_f32(ha),
            episode.n_steps
        )?;
    }
    out.flush()
}

/// `printf("%.9g")`-like formatting: 9 significant digits, enough to round-trip any `f32`.
fn format_f32(value: f64) -> String {
    format!("{:.8e}", value as f32)
}
