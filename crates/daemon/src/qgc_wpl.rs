//! QGC WPL 110 mission files (what QGroundControl, MAVProxy's `wp load` and pymavlink's `mavwp`
//! read and write): one header line, then one tab-separated item per line,
//! `seq current frame command p1 p2 p3 p4 x/lat y/lon z/alt autocontinue`.

use sightline_mavlink::dialect::{MISSION_ITEM_INT_DATA, MavCmd, MavFrame, MavMissionType};

use super::DaemonError;

/// The header line.
pub const HEADER: &str = "QGC WPL 110";

fn err(file: &str, line: usize, message: impl Into<String>) -> DaemonError {
    DaemonError::Mission {
        file: file.to_string(),
        line,
        message: message.into(),
    }
}

/// Parses a QGC WPL 110 text into MISSION_ITEM_INT items (lat/lon as degE7 for global frames).
/// `file` names the text in errors, which also give the line.
pub fn parse(file: &str, text: &str) -> Result<Vec<MISSION_ITEM_INT_DATA>, DaemonError> {
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h.trim() == HEADER => {}
        Some((_, h)) => return Err(err(file, 1, format!("expected {HEADER:?}, got {h:?}"))),
        None => return Err(err(file, 1, "empty file")),
    }
    let mut items = Vec::new();
    for (i, line) in lines {
        let n = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let f: Vec<&str> = line.split_whitespace().collect();
        if f.len() != 12 {
            return Err(err(file, n, format!("expected 12 fields, got {}", f.len())));
        }
        let int = |k: usize, name: &str| -> Result<i64, DaemonError> {
            f[k].parse::<f64>()
                .ok()
                .filter(|v| v.is_finite() && v.fract() == 0.0)
                .map(|v| v as i64)
                .ok_or_else(|| err(file, n, format!("{name} = {:?} is not an integer", f[k])))
        };
        let real = |k: usize, name: &str| -> Result<f64, DaemonError> {
            f[k].parse::<f64>()
                .ok()
                .filter(|v| v.is_finite())
                .ok_or_else(|| {
                    err(
                        file,
                        n,
                        format!("{name} = {:?} is not a finite number", f[k]),
                    )
                })
        };
        let seq = int(0, "seq")?;
        if seq != items.len() as i64 {
            return Err(err(
                file,
                n,
                format!("seq = {seq}, expected {}", items.len()),
            ));
        }
        let frame_id = int(2, "frame")?;
        let frame: MavFrame = u8::try_from(frame_id)
            .ok()
            .and_then(num_traits::FromPrimitive::from_u8)
            .ok_or_else(|| err(file, n, format!("frame = {frame_id} is not a MAV_FRAME")))?;
        let command_id = int(3, "command")?;
        let command: MavCmd = u16::try_from(command_id)
            .ok()
            .and_then(num_traits::FromPrimitive::from_u16)
            .ok_or_else(|| err(file, n, format!("command = {command_id} is not a MAV_CMD")))?;
        let global = is_global(frame);
        let (x, y) = (real(8, "x")?, real(9, "y")?);
        let (x, y) = if global {
            if x.abs() > 90.0 || y.abs() > 180.0 {
                return Err(err(
                    file,
                    n,
                    format!("latitude {x} / longitude {y} out of range"),
                ));
            }
            ((x * 1e7).round() as i32, (y * 1e7).round() as i32)
        } else {
            (x.round() as i32, y.round() as i32)
        };
        items.push(MISSION_ITEM_INT_DATA {
            param1: real(4, "param1")? as f32,
            param2: real(5, "param2")? as f32,
            param3: real(6, "param3")? as f32,
            param4: real(7, "param4")? as f32,
            x,
            y,
            z: real(10, "z")? as f32,
            seq: seq as u16,
            command,
            target_system: 0,
            target_component: 0,
            frame,
            current: u8::from(int(1, "current")? != 0),
            autocontinue: u8::from(int(11, "autocontinue")? != 0),
            mission_type: MavMissionType::MAV_MISSION_TYPE_MISSION,
        });
    }
    if items.is_empty() {
        return Err(err(file, 1, "no mission items"));
    }
    Ok(items)
}

/// Writes items as a QGC WPL 110 text, the inverse of [`parse`] (lat/lon of global frames in
/// degrees to 8 decimals, the 1.1 mm of degE7).
pub fn format(items: &[MISSION_ITEM_INT_DATA]) -> String {
    let mut out = format!("{HEADER}\n");
    for (i, it) in items.iter().enumerate() {
        let global = is_global(it.frame);
        let (x, y) = if global {
            (
                format!("{:.8}", f64::from(it.x) * 1e-7),
                format!("{:.8}", f64::from(it.y) * 1e-7),
            )
        } else {
            (it.x.to_string(), it.y.to_string())
        };
        out.push_str(&format!(
            "{i}\t{}\t{}\t{}\t{}\t{}\t{}\t{}\t{x}\t{y}\t{:.3}\t{}\n",
            it.current,
            it.frame as u8,
            it.command as u16,
            it.param1,
            it.param2,
            it.param3,
            it.param4,
            it.z,
            it.autocontinue
        ));
    }
    out
}

/// Reads a QGC WPL 110 file.
pub fn load(path: &std::path::Path) -> Result<Vec<MISSION_ITEM_INT_DATA>, DaemonError> {
    let name = path.display().to_string();
    let text =
        std::fs::read_to_string(path).map_err(|e| err(&name, 0, format!("cannot read: {e}")))?;
    parse(&name, &text)
}

/// Whether `frame` gives latitude and longitude (its x and y in degE7 as MISSION_ITEM_INT).
// QGC files still use the *_INT frame numbers the dialect marks deprecated.
#[allow(deprecated)]
fn is_global(frame: MavFrame) -> bool {
    matches!(
        frame,
        MavFrame::MAV_FRAME_GLOBAL
            | MavFrame::MAV_FRAME_GLOBAL_INT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT
            | MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT_INT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT
            | MavFrame::MAV_FRAME_GLOBAL_TERRAIN_ALT_INT
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    const SURVEY: &str = include_str!("../../../config/missions/one-landmark-survey.waypoints");

    #[test]
    fn shipped_survey_parses() {
        let items = parse("survey", SURVEY).unwrap();
        assert_eq!(items.len(), 3);
        assert_eq!(items[1].command, MavCmd::MAV_CMD_NAV_TAKEOFF);
        assert_eq!(items[2].frame, MavFrame::MAV_FRAME_GLOBAL_RELATIVE_ALT);
        assert_eq!(items[2].x, 327_765_197);
    }

    #[test]
    fn format_is_the_inverse_of_parse() {
        let items = parse("survey", SURVEY).unwrap();
        let again = parse("again", &format(&items)).unwrap();
        assert_eq!(items, again);
    }

    #[test]
    fn errors_name_the_line() {
        let e = parse("f", "QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t1\t2\n").unwrap_err();
        assert!(
            e.to_string().contains("f:2") && e.to_string().contains("12 fields"),
            "{e}"
        );
        let e = parse("f", "QGC WPL 100\n").unwrap_err();
        assert!(e.to_string().contains("f:1"), "{e}");
        let bad = SURVEY.replace(
            "\t16\t0\t0\t0\t0\t32.77651966\t35.02523475",
            "\t99999\t0\t0\t0\t0\t32.77651966\t35.02523475",
        );
        let e = parse("f", &bad).unwrap_err();
        assert!(
            e.to_string().contains("f:4") && e.to_string().contains("99999"),
            "{e}"
        );
        let bad = SURVEY.replace("10.000\t1\n", "nan\t1\n");
        assert!(
            parse("f", &bad)
                .unwrap_err()
                .to_string()
                .contains("not a finite")
        );
    }
}
