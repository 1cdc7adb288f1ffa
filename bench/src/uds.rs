//! What a user would build otherwise: the same 1 → n → 1 loop over blocking Unix domain
//! stream sockets, one connection per echo, the same bytes on the wire as the fleet's samples
//! (a 40-byte poses header + 24 bytes per robot out, a 56-byte command back).

use std::io::{Read, Write};
use std::os::unix::net::{UnixListener, UnixStream};
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use formation::msg::{monotonic_ns, CommandMsg, PoseEntry};
use formation::stats::LoopWindow;

use crate::baseline::{DriverArgs, EchoArgs, Ticker};

const HEADER: usize = 40;
const POSE: usize = 24;
const CMD: usize = 56;

fn encode_poses(buf: &mut Vec<u8>, k: u64, t_pub: u64, poses: &[PoseEntry]) {
    buf.clear();
    buf.extend_from_slice(&k.to_le_bytes());
    buf.extend_from_slice(&0u64.to_le_bytes()); // scenario hash
    buf.extend_from_slice(&0f64.to_le_bytes()); // t
    buf.extend_from_slice(&t_pub.to_le_bytes());
    buf.extend_from_slice(&(poses.len() as u32).to_le_bytes());
    buf.extend_from_slice(&0u32.to_le_bytes());
    for p in poses {
        for v in [p.x, p.y, p.theta] {
            buf.extend_from_slice(&v.to_le_bytes());
        }
    }
}

fn u64_at(b: &[u8], at: usize) -> u64 {
    let mut w = [0u8; 8];
    w.copy_from_slice(&b[at..at + 8]);
    u64::from_le_bytes(w)
}

fn encode_cmd(c: &CommandMsg) -> [u8; CMD] {
    let mut b = [0u8; CMD];
    b[0..8].copy_from_slice(&c.k.to_le_bytes());
    b[8..16].copy_from_slice(&c.scenario_hash.to_le_bytes());
    b[16..24].copy_from_slice(&c.v.to_le_bytes());
    b[24..32].copy_from_slice(&c.w.to_le_bytes());
    b[32..40].copy_from_slice(&c.t_wake_ns.to_le_bytes());
    b[40..48].copy_from_slice(&c.t_publish_ns.to_le_bytes());
    b[48..52].copy_from_slice(&c.agent_id.to_le_bytes());
    b
}

fn decode_cmd(b: &[u8; CMD]) -> CommandMsg {
    let mut id = [0u8; 4];
    id.copy_from_slice(&b[48..52]);
    CommandMsg {
        k: u64_at(b, 0),
        scenario_hash: u64_at(b, 8),
        v: f64::from_bits(u64_at(b, 16)),
        w: f64::from_bits(u64_at(b, 24)),
        t_wake_ns: u64_at(b, 32),
        t_publish_ns: u64_at(b, 40),
        agent_id: u32::from_le_bytes(id),
        _reserved: 0,
    }
}

/// The "plant" side: accepts n connections, then writes every step's poses to each and reads
/// each one's command (blocking reads, in id order).
pub fn driver(a: &DriverArgs) -> anyhow::Result<()> {
    formation::sched::apply(a.pin_cpu, None, None);
    let n = a.n;
    let listener =
        UnixListener::bind(&a.prefix).with_context(|| format!("binding socket {}", a.prefix))?;
    let mut streams: Vec<Option<UnixStream>> = (0..n).map(|_| None).collect();
    for _ in 0..n {
        let (mut s, _) = listener.accept().context("accepting an echo")?;
        let mut id = [0u8; 4];
        s.read_exact(&mut id).context("reading an echo's id")?;
        let id = u32::from_le_bytes(id) as usize;
        if id >= n || streams[id].is_some() {
            bail!("echo announced a bad or duplicate id {id}");
        }
        s.set_read_timeout(Some(a.timeout()))
            .context("setting a read timeout")?;
        streams[id] = Some(s);
    }
    let mut streams: Vec<UnixStream> = streams.into_iter().flatten().collect();
    let _ = std::fs::remove_file(&a.prefix);

    let poses = crate::baseline::poses(n);
    let mut stats = crate::baseline::DriverStats::new(n, a);
    let mut ticker = Ticker::new(a.rate_hz);
    let mut buf = Vec::with_capacity(HEADER + POSE * n);
    let mut cmds = Vec::with_capacity(n);
    for k in 0..a.warmup + a.steps {
        stats.begin(k);
        let deadline = ticker.wait(&mut stats);
        let t_pub = monotonic_ns();
        encode_poses(&mut buf, k, t_pub, &poses);
        for s in &mut streams {
            s.write_all(&buf).context("sending poses")?;
        }
        cmds.clear();
        let mut last = t_pub;
        for s in &mut streams {
            let mut b = [0u8; CMD];
            s.read_exact(&mut b).context("reading a command")?;
            let rx = monotonic_ns();
            let c = decode_cmd(&b);
            if c.k != k {
                bail!("command of step {} during step {k}", c.k);
            }
            last = rx;
            cmds.push((c, rx));
        }
        if k >= a.warmup {
            stats.record(t_pub, last, deadline, &cmds);
        }
    }
    stats.write(a)
}

/// One "agent": reads each poses frame, answers with one command.
pub fn echo(a: &EchoArgs) -> anyhow::Result<()> {
    formation::sched::apply(a.pin_cpu, None, None);
    let end = Instant::now() + Duration::from_secs(30);
    let mut s = loop {
        match UnixStream::connect(&a.prefix) {
            Ok(s) => break s,
            Err(e) if Instant::now() < end => {
                tracing::debug!("connecting to {}: {e}; retrying", a.prefix);
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(e) => return Err(e).with_context(|| format!("connecting to {}", a.prefix)),
        }
    };
    s.write_all(&(a.id as u32).to_le_bytes())
        .context("announcing the id")?;
    s.set_read_timeout(Some(a.timeout()))
        .context("setting a read timeout")?;
    let mut buf = vec![0u8; HEADER + POSE * a.n];
    let mut poses = Vec::with_capacity(a.n);
    let mut window = LoopWindow::default();
    loop {
        s.read_exact(&mut buf).context("reading poses")?;
        let t_wake = monotonic_ns();
        window.step();
        let k = u64_at(&buf, 0);
        poses.clear();
        poses.extend(buf[HEADER..].chunks_exact(POSE).map(|p| PoseEntry {
            x: f64::from_bits(u64_at(p, 0)),
            y: f64::from_bits(u64_at(p, 8)),
            theta: f64::from_bits(u64_at(p, 16)),
        }));
        let cmd = CommandMsg {
            k,
            scenario_hash: 0,
            v: poses.first().map_or(0.0, |p: &PoseEntry| p.x),
            w: 0.0,
            t_wake_ns: t_wake,
            t_publish_ns: monotonic_ns(),
            agent_id: a.id as u32,
            _reserved: 0,
        };
        s.write_all(&encode_cmd(&cmd))
            .context("sending a command")?;
        if k + 1 >= a.total_steps {
            return a.write_stats(&mut window);
        }
    }
}
