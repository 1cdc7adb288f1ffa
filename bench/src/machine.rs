//! What machine a table was measured on: every table carries it.

use serde::Serialize;

/// The machine header of a report.
#[derive(Clone, Debug, Serialize)]
pub struct Machine {
    /// Online CPUs (what the scheduler may use).
    pub cpus: usize,
    /// CPU model, from /proc/cpuinfo.
    pub cpu_model: String,
    /// `uname -r`.
    pub kernel: String,
    /// Whether this is a virtual machine, and how that was detected.
    pub vm: String,
    /// UTC date and time of the run.
    pub date_utc: String,
    /// 1-minute load average at the start and end of the run: other work on the machine.
    pub load_start: f64,
    /// See `load_start`.
    pub load_end: f64,
}

fn read(path: &str) -> String {
    std::fs::read_to_string(path)
        .map(|s| s.trim().to_owned())
        .unwrap_or_default()
}

/// The current 1-minute load average (0 if unreadable).
pub fn load1() -> f64 {
    read("/proc/loadavg")
        .split_whitespace()
        .next()
        .and_then(|v| v.parse().ok())
        .unwrap_or(0.0)
}

impl Machine {
    /// Probes the machine now.
    pub fn probe() -> Self {
        let cpuinfo = read("/proc/cpuinfo");
        let cpu_model = cpuinfo
            .lines()
            .find_map(|l| l.strip_prefix("model name"))
            .map(|l| l.trim_start_matches([' ', '\t', ':']).to_owned())
            .unwrap_or_else(|| "unknown".into());
        let hypervisor = cpuinfo
            .lines()
            .any(|l| l.starts_with("flags") && l.split_whitespace().any(|f| f == "hypervisor"));
        let vendor = read("/sys/class/dmi/id/sys_vendor");
        let product = read("/sys/class/dmi/id/product_name");
        let vm = match (hypervisor, vendor.is_empty() && product.is_empty()) {
            (true, false) => format!("yes (hypervisor flag; {vendor} {product})"),
            (true, true) => "yes (hypervisor flag)".into(),
            (false, false) => format!("not detected ({vendor} {product})"),
            (false, true) => "not detected".into(),
        };
        Self {
            cpus: std::thread::available_parallelism().map_or(1, |n| n.get()),
            cpu_model,
            kernel: read("/proc/sys/kernel/osrelease"),
            vm,
            date_utc: utc_now(),
            load_start: load1(),
            load_end: 0.0,
        }
    }

    /// The header lines printed above a table.
    pub fn header(&self) -> String {
        format!(
            "machine: {} CPUs ({}), kernel {}, VM: {}\ndate: {} UTC; load average (1 min) {:.2} at start, {:.2} at end",
            self.cpus,
            self.cpu_model,
            self.kernel,
            self.vm,
            self.date_utc,
            self.load_start,
            self.load_end
        )
    }
}

/// `YYYY-MM-DD HH:MM:SS` in UTC, without a date crate (days-to-civil after H. Hinnant).
fn utc_now() -> String {
    let secs = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_secs()) as i64;
    let (days, rem) = (secs.div_euclid(86_400), secs.rem_euclid(86_400));
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02} {:02}:{:02}:{:02}",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}
