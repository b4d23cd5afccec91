//! `controller check`'s text: per drive what it is, then each step of its boot as the dry run
//! went — what it found, what the boot would write, where the boot would refuse it (the
//! refusal's own words) — and how slowly it answered. No rule is restated here: every line
//! comes from the plan's run.

use std::fmt::Write;

use bridge::bus_file::BusSetup;

use super::report::DriveSurvey;

pub fn describe_survey(setup: &BusSetup, drives: &[DriveSurvey]) -> String {
    let mut out = String::new();
    for d in drives {
        let id = &d.identity;
        let _ = writeln!(
            out,
            "node {} (leg {}): {} — device type {:#010x}, vendor {:#010x}, product {:#010x}, revision {:#010x}, serial {}",
            id.node,
            d.leg + 1,
            id.name.as_deref().unwrap_or("(no name, 0x1008 absent)"),
            id.device_type,
            id.vendor_id,
            id.product_code,
            id.revision,
            id.serial
        );
        for step in &d.steps {
            let _ = writeln!(out, "  {}", step.found);
            for w in &step.writes {
                let _ = writeln!(out, "    boot would write {w}");
            }
            if let Some(r) = &step.refusal {
                let _ = writeln!(out, "    the boot would refuse this drive: {r}");
            }
        }
        let sdo_timeout_ms = setup.drives.get(d.leg).and_then(|want| want.sdo_timeout).map(|t| t.as_millis() as f64);
        let note = match sdo_timeout_ms {
            Some(t) if d.slowest_sdo_answer_ms > t / 2.0 => format!(" — more than half its sdo_timeout_ms ({t:.0} ms): raise it"),
            Some(t) => format!(" (sdo_timeout_ms {t:.0})"),
            None => String::new(),
        };
        let _ = writeln!(out, "  slowest SDO answer {:.1} ms{note}", d.slowest_sdo_answer_ms);
    }
    out.push_str("nothing was written and no node was started\n");
    out
}
