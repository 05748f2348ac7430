//! `timing.png` (`cmt run` only): per task, histograms of wake-up latency, execution and response.

use plotters::prelude::*;
use plotters::style::text_anchor;

use super::chart::{Axis, WIDE_W};
use super::data::{Csv, Run};
use super::style::{bold, fmt_num, fmt_us, font, tick, CMT_LINE};
use super::{DynResult, Picture};

fn percentile(sorted: &[f64], p: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let i = ((p / 100.0) * (sorted.len() - 1) as f64).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

pub(super) fn timing(run: &Run, tm: &Csv) -> DynResult<Picture> {
    let tasks_all = tm.text("task");
    let mut tasks: Vec<String> = Vec::new();
    for t in tasks_all {
        if !tasks.contains(t) {
            tasks.push(t.clone());
        }
    }
    let order = ["detect", "avoid", "acm", "ivp", "plant", "recorder"];
    tasks.sort_by_key(|t| order.iter().position(|o| o == t).unwrap_or(order.len()));
    let metrics = [
        ("wake_latency_us", "wake-up latency"),
        ("exec_us", "execution"),
        ("response_us", "response"),
    ];
    let speed = run
        .summary
        .as_ref()
        .and_then(|s| s.get("speed"))
        .and_then(|v| v.as_f64())
        .unwrap_or(1.0);
    let period_us = 125_000.0 / speed;
    let (w, h) = (WIDE_W, 70 + 300 * tasks.len().max(1) as u32);
    let file = "timing.png".to_string();
    let title = format!(
        "{}: task timing of the multi-process run (speed {}×, detection period {} µs)",
        run.name,
        fmt_num(speed),
        fmt_num(period_us)
    );
    let path = run.dir.join(&file);
    {
        let root = BitMapBackend::new(&path, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let (top, rest) = root.split_vertically(60);
        top.draw_text(&title, &bold(24), (20, 16))?;
        let cells = rest.split_evenly((tasks.len().max(1), metrics.len()));
        for (ti, task) in tasks.iter().enumerate() {
            let deadline = if task == "avoid" {
                16.0 * period_us
            } else {
                period_us
            };
            for (mi, (col, label)) in metrics.iter().enumerate() {
                let area = &cells[ti * metrics.len() + mi];
                let data = tm.col(col);
                let mut v: Vec<f64> = tasks_all
                    .iter()
                    .zip(data)
                    .filter(|(t, x)| *t == task && x.is_finite())
                    .map(|(_, x)| *x)
                    .collect();
                let total = v.len();
                // zero times (cycles that did not run) have no place on a log axis: counted in the caption
                v.retain(|x| *x > 0.0);
                let zeros = total - v.len();
                v.sort_by(|a, b| a.total_cmp(b));
                let cap = format!("{task} {label}");
                if v.is_empty() {
                    area.draw_text(&format!("{cap}: no samples"), &font(17), (40, 40))?;
                    continue;
                }
                let (mn, mx) = (v[0], v[v.len() - 1]);
                let show_deadline = *col == "response_us";
                let hi_x = if show_deadline {
                    mx.max(deadline * 1.2)
                } else {
                    mx * 1.5
                };
                let lo_x = (mn / 1.5).max(0.01);
                let nb = 40usize;
                let (l0, l1) = (lo_x.ln(), hi_x.ln());
                let mut counts = vec![0usize; nb];
                for x in &v {
                    let k = (((x.ln() - l0) / (l1 - l0)) * nb as f64).floor() as isize;
                    counts[k.clamp(0, nb as isize - 1) as usize] += 1;
                }
                let cmax = *counts.iter().max().unwrap_or(&1) as f64;
                let xaxis = Axis::log(lo_x, hi_x);
                let yaxis = Axis::log(0.7, (cmax * 2.0).max(10.0));
                let p50 = percentile(&v, 50.0);
                let p99 = percentile(&v, 99.0);
                let mut chart = ChartBuilder::on(area)
                    .margin(10)
                    .margin_right(20)
                    .caption(
                        format!(
                            "{cap}: p50 {}, p99 {}, max {} µs (n {}{})",
                            fmt_us(p50),
                            fmt_us(p99),
                            fmt_us(mx),
                            v.len(),
                            if zeros > 0 {
                                format!(" + {zeros} zero")
                            } else {
                                String::new()
                            },
                        ),
                        font(15),
                    )
                    .x_label_area_size(40)
                    .y_label_area_size(60)
                    .build_cartesian_2d(xaxis, yaxis)?;
                chart
                    .configure_mesh()
                    .x_label_formatter(&tick)
                    .y_label_formatter(&tick)
                    .light_line_style(RGBColor(242, 242, 242))
                    .x_desc("µs (log)")
                    .y_desc("cycles (log)")
                    .label_style(font(13))
                    .axis_desc_style(font(14))
                    .draw()?;
                chart.draw_series(counts.iter().enumerate().filter(|(_, c)| **c > 0).map(
                    |(k, c)| {
                        let a = (l0 + (l1 - l0) * k as f64 / nb as f64).exp();
                        let b = (l0 + (l1 - l0) * (k + 1) as f64 / nb as f64).exp();
                        Rectangle::new([(a, 0.7), (b, *c as f64)], CMT_LINE.filled())
                    },
                ))?;
                for (x, c, name) in [
                    (p50, RGBColor(30, 160, 50), "p50"),
                    (p99, RGBColor(255, 140, 0), "p99"),
                ] {
                    chart.draw_series(std::iter::once(PathElement::new(
                        vec![(x, 0.7), (x, cmax * 2.0)],
                        c.stroke_width(2),
                    )))?;
                    chart.draw_series(std::iter::once(Text::new(
                        name,
                        (x, cmax * 1.6),
                        font(13).color(&c),
                    )))?;
                }
                if show_deadline {
                    chart.draw_series(DashedLineSeries::new(
                        vec![(deadline, 0.7), (deadline, cmax * 2.0)],
                        8,
                        5,
                        RGBColor(214, 39, 40).stroke_width(2),
                    ))?;
                    chart.draw_series(std::iter::once(Text::new(
                        "deadline",
                        (deadline, cmax * 1.2),
                        font(13)
                            .color(&RGBColor(214, 39, 40))
                            .pos(text_anchor::Pos::new(
                                text_anchor::HPos::Right,
                                text_anchor::VPos::Top,
                            )),
                    )))?;
                }
            }
        }
        root.present()?;
    }
    Ok(Picture {
        file,
        width: w,
        height: h,
        title,
    })
}
