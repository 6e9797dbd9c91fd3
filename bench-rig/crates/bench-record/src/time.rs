//! The one wall clock of the bench (UTC, ns since the Unix epoch) and its calendar forms:
//! the recording's log time, run-folder stamps and ISO 8601 in summaries.

/// UTC now, ns since the Unix epoch (0 if the clock is before it).
pub fn utc_now_ns() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64)
}

/// UTC calendar date and time of `secs` since the epoch, without a date crate: days since
/// epoch → civil date (Hinnant's algorithm). (year, month, day, hour, minute, second)
fn civil(secs: u64) -> (i64, i64, i64, u64, u64, u64) {
    let (days, rem) = ((secs / 86_400) as i64, secs % 86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    (y, m, d, rem / 3600, rem % 3600 / 60, rem % 60)
}

/// The run folder's time stamp, `YYYYMMDD-HHMMSS` (UTC).
pub fn timestamp() -> String {
    let (y, m, d, hh, mm, ss) = civil(utc_now_ns() / 1_000_000_000);
    format!("{y:04}{m:02}{d:02}-{hh:02}{mm:02}{ss:02}")
}

/// A file-name form of ISO 8601 UTC (no colons), to the second: `2026-12-23T18-40-00Z`.
pub fn utc_file_stamp(ns: u64) -> String {
    let (y, m, d, hh, mm, ss) = civil(ns / 1_000_000_000);
    format!("{y:04}-{m:02}-{d:02}T{hh:02}-{mm:02}-{ss:02}Z")
}

/// ISO 8601 UTC of `ns` since the epoch, to the millisecond: `2026-12-16T20:30:12.123Z`.
pub fn utc_iso8601(ns: u64) -> String {
    let (y, m, d, hh, mm, ss) = civil(ns / 1_000_000_000);
    format!("{y:04}-{m:02}-{d:02}T{hh:02}:{mm:02}:{ss:02}.{:03}Z", ns % 1_000_000_000 / 1_000_000)
}
