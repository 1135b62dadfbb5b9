//! MCAP (issue 21 items 2 and 4): the flight recorder's files read back by the `mcap`
//! crate's readers with every message decoded as the type its schema names; a
//! kill -9 of a recording iard (the real binary) and a read of everything before its
//! open chunk; a CSV recording and an MCAP of the same samples replayed bit for bit
//! alike; cut, garbage and rate-changing files refused with the place named.

use iar::grpc::pb;
use prost::Message as _;
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

struct Reap(std::process::Child);
impl Drop for Reap {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn recordings(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .map(|rd| {
            rd.flatten()
                .map(|e| e.path())
                .filter(|p| p.extension().is_some_and(|x| x == "mcap"))
                .collect()
        })
        .unwrap_or_default();
    v.sort();
    v
}

/// The message names a FileDescriptorSet defines (package-qualified).
fn defined_messages(fds_bytes: &[u8]) -> Vec<String> {
    let fds = prost_types::FileDescriptorSet::decode(fds_bytes)
        .expect("schema data is a FileDescriptorSet");
    fds.file
        .iter()
        .flat_map(|f| {
            let pkg = f.package().to_string();
            f.message_type
                .iter()
                .map(move |m| format!("{pkg}.{}", m.name()))
        })
        .collect()
}

/// Decodes a message as the type its schema names; the decoded type must be the
/// one the topic carries, and its schema data must define it.
#[derive(Default, Debug)]
struct Decoded {
    per_topic: BTreeMap<String, u64>,
    position_times: Vec<f64>,
    das: Vec<pb::DasSample>,
    /// Each DAS sample's message log time.
    das_log_ns: Vec<u64>,
    /// (log time, the sampling loop's own lost samples so far) of each status.
    statuses: Vec<(u64, u64)>,
    das_gaps: u64,
    position_gaps: u64,
}

fn decode(m: &mcap::Message<'_>, out: &mut Decoded) {
    let schema = m
        .channel
        .schema
        .as_ref()
        .expect("every channel has a schema");
    assert_eq!(schema.encoding, "protobuf");
    assert_eq!(m.channel.message_encoding, "protobuf");
    assert!(
        defined_messages(&schema.data).contains(&schema.name),
        "{} not in its schema data",
        schema.name
    );
    let expected_topic = match schema.name.as_str() {
        "iar.v1.PositionBatch" => {
            let b = pb::PositionBatch::decode(&m.data[..]).unwrap();
            out.position_times
                .extend(b.samples.iter().map(|s| s.sample_time_s));
            out.position_gaps += b.gap_count;
            "/iar/position"
        }
        "iar.v1.DasSampleBatch" => {
            let b = pb::DasSampleBatch::decode(&m.data[..]).unwrap();
            assert!(b.setup.is_some(), "every DAS batch carries its set-up");
            out.das_gaps += b.gap_count;
            out.das_log_ns.extend(b.samples.iter().map(|_| m.log_time));
            out.das.extend(b.samples);
            "/iar/das"
        }
        "iar.v1.TableStatus" => {
            pb::TableStatus::decode(&m.data[..]).unwrap();
            "/iar/table"
        }
        "iar.v1.SystemStatus" => {
            let s = pb::SystemStatus::decode(&m.data[..]).unwrap();
            assert!(
                s.uptime_s > 0.0,
                "a status decoded as its type has the daemon's uptime"
            );
            out.statuses
                .push((m.log_time, s.lost_samples.max(s.gap_samples_total)));
            "/iar/status"
        }
        "iar.v1.ExperimentEvent" => {
            pb::ExperimentEvent::decode(&m.data[..]).unwrap();
            "/iar/experiment"
        }
        other => panic!("unexpected schema {other}"),
    };
    assert_eq!(m.channel.topic, expected_topic);
    *out.per_topic.entry(m.channel.topic.clone()).or_default() += 1;
}

/// The raw samples: indices increase, and they jump (the proto: samples lost) by no
/// more than the recorder's own lag (the batches' gap_count) and the sampling loop's
/// losses (the last status's lost samples, up to that status).
fn check_consecutive(d: &Decoded) {
    let &(t_last, lost) = d.statuses.last().expect("statuses recorded");
    let mut jumps = 0;
    for (w, t) in d.das.windows(2).zip(&d.das_log_ns[1..]) {
        assert!(w[1].index > w[0].index, "indices increase");
        if *t <= t_last {
            jumps += w[1].index - w[0].index - 1;
        }
    }
    assert!(
        jumps <= d.das_gaps + lost,
        "{jumps} samples missing, {} counted by the recorder, {lost} by the loop",
        d.das_gaps
    );
}

/// Records from iard (the real binary, simulated lab) with a small file and chunk
/// size until two files are finished and a third has a complete chunk, then kill -9.
/// The finished files read through their summary (indexed) and the strict linear
/// reader; the killed one through the lenient chunk reader up to its open chunk.
#[test]
fn a_kill_9_loses_at_most_the_open_chunk_and_every_message_decodes() {
    let state = tempfile::tempdir().unwrap();
    let rec_dir = state.path().join("recordings");
    let cfg = state.path().join("iard.toml");
    std::fs::write(
        &cfg,
        "[rt]\npriority = 0\n[record]\nenabled = true\nmax_file_bytes = 300000\nchunk_bytes = 32768\ncompression = \"zstd\"\n",
    )
    .unwrap();
    let port = free_port();
    let log = std::fs::File::create(state.path().join("iard.log")).unwrap();
    let mut child = Reap(
        std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
            .args(["--web-listen", ""])
            .args(["--config", cfg.to_str().unwrap()])
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .args(["--state-dir", state.path().to_str().unwrap()])
            .stdout(std::process::Stdio::null())
            .stderr(log)
            .spawn()
            .unwrap(),
    );
    let deadline = Instant::now() + Duration::from_secs(120);
    loop {
        let files = recordings(&rec_dir);
        // A file's first chunk holds its schemas and channels (the five schemas'
        // data exceed a chunk); the second, messages.
        if files.len() >= 3 && complete_chunks(&std::fs::read(files.last().unwrap()).unwrap()) >= 2
        {
            break;
        }
        assert!(
            Instant::now() < deadline,
            "no rolled recordings: {files:?}; log: {}",
            std::fs::read_to_string(state.path().join("iard.log")).unwrap_or_default()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    // SIGKILL: nothing of the daemon runs after it.
    child.0.kill().unwrap();
    child.0.wait().unwrap();
    let files = recordings(&rec_dir);
    assert!(files.len() >= 3, "{files:?}");
    let (finished, killed) = files.split_at(files.len() - 1);
    let mut all = Decoded::default();
    for f in finished {
        let bytes = std::fs::read(f).unwrap();
        let summary = mcap::Summary::read(&bytes)
            .unwrap()
            .unwrap_or_else(|| panic!("{f:?}: a rolled file has its summary"));
        assert!(!summary.chunk_indexes.is_empty());
        assert!(
            summary
                .chunk_indexes
                .iter()
                .all(|c| c.compression == "zstd")
        );
        assert!(
            bytes.len() as u64 <= 300000 + 300000 / 2,
            "{f:?}: {} bytes for max_file_bytes 300000",
            bytes.len()
        );
        // Strict reading (end magic required) of every message.
        let mut d = Decoded::default();
        for m in mcap::MessageStream::new(&bytes).unwrap() {
            decode(&m.unwrap(), &mut d);
        }
        let stats = summary.stats.clone().expect("statistics");
        assert_eq!(stats.message_count, d.per_topic.values().sum::<u64>());
        // The indexed path through the summary gives the same messages.
        let mut indexed = 0u64;
        for ci in &summary.chunk_indexes {
            for m in summary.stream_chunk(&bytes, ci).unwrap() {
                m.unwrap();
                indexed += 1;
            }
        }
        assert_eq!(indexed, stats.message_count);
        for (k, v) in &d.per_topic {
            *all.per_topic.entry(k.clone()).or_default() += v;
        }
        all.position_times.extend(d.position_times);
        all.das.extend(d.das);
        all.das_log_ns.extend(d.das_log_ns);
        all.statuses.extend(d.statuses);
        all.das_gaps += d.das_gaps;
        all.position_gaps += d.position_gaps;
    }
    // The killed file: its complete chunks, found by walking the records (opcode,
    // u64 length) from the end of the magic; the lenient reader reads exactly those.
    let bytes = std::fs::read(&killed[0]).unwrap();
    let complete_chunks = complete_chunks(&bytes);
    assert!(complete_chunks >= 2, "the killed file has complete chunks");
    assert!(
        mcap::Summary::read(&bytes).map_or(true, |s| s.is_none()),
        "no summary: killed"
    );
    let mut chunks_read = 0usize;
    let mut d = Decoded::default();
    for r in mcap::read::LinearReader::new_with_options(
        &bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .unwrap()
    {
        match r {
            Ok(mcap::records::Record::Chunk { .. }) => chunks_read += 1,
            Ok(_) => {}
            Err(_) => break,
        }
    }
    assert_eq!(chunks_read, complete_chunks);
    // Messages of those chunks, decoded (ChunkFlattener reads into the chunks).
    let mut channels = mcap::read::ChannelAccumulator::default();
    for r in mcap::read::ChunkFlattener::new_with_options(
        &bytes,
        mcap::read::Options::IgnoreEndMagic.into(),
    )
    .unwrap()
    {
        let rec = match r {
            Ok(rec) => rec,
            Err(e) => {
                eprintln!("flattener stopped: {e}");
                break;
            }
        };
        match rec {
            mcap::records::Record::Schema { header, data } => {
                channels.add_schema(header, data).unwrap();
            }
            mcap::records::Record::Channel(c) => channels.add_channel(c).unwrap(),
            mcap::records::Record::Message { header, data } => {
                let channel = channels
                    .get(header.channel_id)
                    .expect("channel before message");
                decode(
                    &mcap::Message {
                        channel,
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                    },
                    &mut d,
                );
            }
            _ => {}
        }
    }
    assert!(
        !d.das.is_empty(),
        "the killed file's complete chunks hold DAS samples"
    );
    // The killed file goes on from the finished ones (check_consecutive: nothing lost
    // across the rolls that the loop did not lose).
    let last = all.das.last().unwrap().index;
    let next = d.das.first().unwrap().index;
    assert!(next > last, "{last} → {next}");
    all.das.extend(d.das);
    all.das_log_ns.extend(d.das_log_ns);
    all.statuses.extend(d.statuses);
    all.position_times.extend(d.position_times);
    all.das_gaps += d.das_gaps;
    check_consecutive(&all);
    // A position batch and its DAS batch hold the same samples (the same times).
    let das_times: Vec<f64> = all.das.iter().map(|s| s.time_s).collect();
    let n = all.position_times.len().min(das_times.len());
    assert!(n > 1000, "{n} samples");
    assert_eq!(all.position_times[..n], das_times[..n]);
    assert!(
        all.per_topic.contains_key("/iar/status"),
        "{:?}",
        all.per_topic
    );

    // The finished files replay as recordings (the same samples the file holds).
    let out = common_iarctl(&["replay", finished[0].to_str().unwrap(), "--positions"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let mut d0 = Decoded::default();
    for m in mcap::MessageStream::new(&std::fs::read(&finished[0]).unwrap()).unwrap() {
        decode(&m.unwrap(), &mut d0);
    }
    assert!(
        text.contains(&format!("samples: {}\n", d0.das.len())),
        "{text}"
    );
    // And `iarctl mcap info` reads the killed one leniently.
    let out = common_iarctl(&["mcap", "info", killed[0].to_str().unwrap()]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("no summary"), "{text}");
}

/// Complete chunk records (opcode 0x06) in a file, walking the records (opcode,
/// u64 length, body) from the end of the magic as the MCAP spec lays them out.
fn complete_chunks(bytes: &[u8]) -> usize {
    let (mut at, mut n) = (8usize, 0usize);
    while at + 9 <= bytes.len() {
        let op = bytes[at];
        let len = u64::from_le_bytes(bytes[at + 1..at + 9].try_into().unwrap()) as usize;
        if at + 9 + len > bytes.len() {
            break;
        }
        if op == 0x06 {
            n += 1;
        }
        at += 9 + len;
    }
    n
}

fn common_iarctl(args: &[&str]) -> std::process::Output {
    super::common::iarctl(args)
}

/// The samples of a CSV recording as an MCAP `/iar/das` channel, written with the
/// `mcap` crate directly (batches of `batch` samples; `setup_of` picks each batch's
/// set-up by its first sample's position).
fn write_das_mcap(
    path: &Path,
    samples: &[iar::das::Sample],
    batch: usize,
    setup_of: impl Fn(usize) -> pb::DasSetup,
) {
    let mut w = mcap::Writer::new(std::io::BufWriter::new(
        std::fs::File::create(path).unwrap(),
    ))
    .unwrap();
    let schema = w
        .add_schema(
            "iar.v1.DasSampleBatch",
            "protobuf",
            iar::feed::descriptor_set(),
        )
        .unwrap();
    let ch = w
        .add_channel(schema, "/iar/das", "protobuf", &BTreeMap::new())
        .unwrap();
    for (k, c) in samples.chunks(batch).enumerate() {
        let b = pb::DasSampleBatch {
            setup: Some(setup_of(k * batch)),
            samples: c
                .iter()
                .map(|s| pb::DasSample {
                    index: s.index,
                    time_s: s.time_s,
                    volts: s.volts,
                    accel_g: s.accel_g,
                    saturated: s.saturated,
                })
                .collect(),
            gap_count: 0,
        };
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: k as u32,
                log_time: 1_000_000 * k as u64,
                publish_time: 1_000_000 * k as u64,
            },
            &b.encode_to_vec(),
        )
        .unwrap();
    }
    w.finish().unwrap();
}

fn read_csv(path: &Path) -> (iar::das::replay::ReplayDas, Vec<iar::das::Sample>) {
    use iar::das::Das as _;
    let mut r = iar::das::replay::ReplayDas::open(path, None, 5.0).unwrap();
    let mut v = Vec::new();
    while let Ok(s) = r.read() {
        v.push(s);
    }
    (r, v)
}

fn setup_from(r: &iar::das::replay::ReplayDas, rate_hz: f64) -> pb::DasSetup {
    let m = r.meta();
    let num = |k: &str| m.get(k).and_then(|v| v.parse().ok()).unwrap_or(0.0);
    pb::DasSetup {
        profile: m.get("das").cloned().unwrap_or_default(),
        rate_hz,
        requested_rate_hz: rate_hz,
        range_g: num("range_g"),
        filter_hz: num("filter_hz"),
        gain_v_per_a: num("gain_v_per_a"),
        seed: m.get("seed").and_then(|v| v.parse().ok()),
    }
}

/// A native CSV recording (the simulated AD1170 under a sine motion) and an MCAP of
/// the same samples written by the `mcap` crate: `replay --positions --dump` prints
/// the same bytes, with and without lost samples (rows 1000–1009 taken out of both),
/// and `--compare` too.
#[test]
fn csv_and_mcap_of_the_same_samples_replay_bit_identically() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("run.csv");
    let out = common_iarctl(&[
        "record",
        "--das",
        "sim",
        "--rate",
        "400",
        "--samples",
        "3000",
        "--motion",
        "sine:0.05:2",
        "--out",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (r, samples) = read_csv(&csv);
    assert_eq!(samples.len(), 3000);
    let rate = r.rate_hz();
    let mcap_path = dir.path().join("run.mcap");
    write_das_mcap(&mcap_path, &samples, 37, |_| setup_from(&r, rate));
    let dump = |p: &Path| {
        let o = common_iarctl(&["replay", p.to_str().unwrap(), "--positions", "--dump"]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o.stdout
    };
    let a = dump(&csv);
    assert_eq!(
        a.iter().filter(|&&b| b == b'\n').count(),
        3001,
        "a header and a row a sample"
    );
    assert_eq!(a, dump(&mcap_path));

    // Lost samples: the same ten rows missing from both.
    let gappy: Vec<_> = samples
        .iter()
        .filter(|s| !(1000..1010).contains(&s.index))
        .cloned()
        .collect();
    let csv_gap = dir.path().join("gap.csv");
    let mut w = iar::das::record::Writer::create(
        &csv_gap,
        iar::das::record::Format::Csv,
        &iar::grpc::convert::das_info(&setup_from(&r, rate)),
    )
    .unwrap();
    for s in &gappy {
        w.write(s).unwrap();
    }
    w.finish().unwrap();
    let mcap_gap = dir.path().join("gap.mcap");
    write_das_mcap(&mcap_gap, &gappy, 50, |_| setup_from(&r, rate));
    let g = dump(&csv_gap);
    assert_eq!(g, dump(&mcap_gap));
    assert_ne!(g, a);
    let summary = |p: &Path| {
        let o = common_iarctl(&["replay", p.to_str().unwrap(), "--positions"]);
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let s = summary(&mcap_gap);
    assert!(s.contains("gaps: 1\n"), "{s}");
    assert_eq!(s, summary(&csv_gap));

    // --compare: two engine configurations over the same samples.
    let ta = dir.path().join("a.toml");
    let tb = dir.path().join("b.toml");
    std::fs::write(&ta, "method = \"trapezoidal\"\n").unwrap();
    std::fs::write(&tb, "method = \"simpson\"\n").unwrap();
    let cmp = |p: &Path| {
        let o = common_iarctl(&[
            "replay",
            p.to_str().unwrap(),
            "--compare",
            ta.to_str().unwrap(),
            tb.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        o.stdout
    };
    assert_eq!(cmp(&csv), cmp(&mcap_path));
}

/// Cut, garbage and rate-changing files: exit 1, the file and the place named, no
/// panic, nothing replayed.
#[test]
fn cut_garbage_and_rate_changing_mcap_files_are_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let samples: Vec<iar::das::Sample> = (0..2000u64)
        .map(|i| iar::das::Sample {
            index: i,
            time_s: (i + 1) as f64 / 500.0,
            volts: 0.001 * (i % 7) as f64,
            accel_g: 0.0002 * (i % 7) as f64,
            saturated: false,
        })
        .collect();
    let setup = |rate_hz: f64| pb::DasSetup {
        profile: "modern".into(),
        rate_hz,
        requested_rate_hz: rate_hz,
        range_g: 1.0,
        filter_hz: 40.0,
        gain_v_per_a: 0.0,
        seed: None,
    };
    let good = dir.path().join("good.mcap");
    write_das_mcap(&good, &samples, 100, |_| setup(500.0));
    let bytes = std::fs::read(&good).unwrap();
    let refused = |p: &Path, needle: &str| {
        let o = common_iarctl(&["replay", p.to_str().unwrap(), "--positions", "--dump"]);
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(1), "{p:?}: {err}");
        assert!(
            err.contains(p.file_name().unwrap().to_str().unwrap()),
            "{err}"
        );
        assert!(err.contains(needle), "{needle:?} in {err}");
        assert!(!err.contains("panicked"), "{err}");
        assert!(o.stdout.is_empty(), "nothing replayed");
    };
    let cut = dir.path().join("cut.mcap");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    refused(&cut, "after message");
    let garbage = dir.path().join("garbage.mcap");
    let mut g = mcap::MAGIC.to_vec();
    g.extend((0..4000u32).map(|i| (i.wrapping_mul(2654435761) >> 13) as u8));
    std::fs::write(&garbage, &g).unwrap();
    refused(&garbage, "message 0");
    let changes = dir.path().join("changes.mcap");
    write_das_mcap(&changes, &samples, 100, |first| {
        setup(if first < 1200 { 500.0 } else { 250.0 })
    });
    refused(&changes, "sample index 1200");
    let empty = dir.path().join("empty.mcap");
    let w = mcap::Writer::new(std::fs::File::create(&empty).unwrap()).unwrap();
    drop(w);
    refused(&empty, "no raw DAS samples");
}

/// `iarctl record --mcap` through a running iard's streams: every message decodes as
/// its schema's type, the raw DAS samples are those the position samples were made
/// from (the same sample times where the two pushed streams overlap), and the file
/// replays as a recording of its DAS samples.
#[test]
fn iarctl_record_mcap_through_the_daemon_streams_replays() {
    let state = tempfile::tempdir().unwrap();
    let cfg = state.path().join("iard.toml");
    std::fs::write(&cfg, "[rt]\npriority = 0\n").unwrap();
    let port = free_port();
    let addr = format!("http://127.0.0.1:{port}");
    let _child = Reap(
        std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
            .args(["--web-listen", ""])
            .args(["--config", cfg.to_str().unwrap()])
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .args(["--state-dir", state.path().to_str().unwrap()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let deadline = Instant::now() + Duration::from_secs(120);
    while !common_iarctl(&["--addr", &addr, "status"]).status.success() {
        assert!(Instant::now() < deadline, "iard did not come up");
        std::thread::sleep(Duration::from_millis(200));
    }
    let file = state.path().join("rec.mcap");
    let out = common_iarctl(&[
        "--addr",
        &addr,
        "record",
        "--mcap",
        file.to_str().unwrap(),
        "--seconds",
        "2",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&file).unwrap();
    assert!(
        mcap::Summary::read(&bytes).unwrap().is_some(),
        "a finished file"
    );
    let mut d = Decoded::default();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        decode(&m.unwrap(), &mut d);
    }
    for t in ["/iar/position", "/iar/das", "/iar/status", "/iar/table"] {
        assert!(d.per_topic.contains_key(t), "{t}: {:?}", d.per_topic);
    }
    assert_eq!(
        (d.das_gaps, d.position_gaps),
        (0, 0),
        "a client that keeps up misses nothing"
    );
    let das_t: Vec<f64> = d.das.iter().map(|s| s.time_s).collect();
    let (lo, hi) = (
        das_t[0].max(d.position_times[0]),
        das_t.last().unwrap().min(*d.position_times.last().unwrap()),
    );
    let a: Vec<f64> = das_t
        .iter()
        .copied()
        .filter(|t| (lo..=hi).contains(t))
        .collect();
    let b: Vec<f64> = d
        .position_times
        .iter()
        .copied()
        .filter(|t| (lo..=hi).contains(t))
        .collect();
    assert!(a.len() > 100, "{} overlapping samples", a.len());
    assert_eq!(a, b);
    let out = common_iarctl(&["replay", file.to_str().unwrap(), "--positions"]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains(&format!("samples: {}\n", d.das.len())),
        "{text}"
    );
}

/// `iarctl experiment export ID --format mcap`: a virtual set of two runs with traces.
/// The events are started, run 1, run 2, summary, ended (the proto's order), the runs
/// are the store's (read with the store's own API), and each trace channel holds the
/// stored trace's points.
#[test]
fn an_experiment_set_exports_as_mcap_with_its_runs_and_traces() {
    let dir = tempfile::tempdir().unwrap();
    let db = dir.path().join("e.sqlite");
    let out = common_iarctl(&[
        "experiment",
        "run",
        "--virtual",
        "--scheme",
        "1",
        "--runs",
        "2",
        "--format",
        "json",
        "--db",
        db.to_str().unwrap(),
        "--trace",
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let store = iar::experiment::store::Store::open(&db).unwrap();
    let set = store.list_sets().unwrap().remove(0);
    let (_, runs) = store.get_set(set.id).unwrap();
    assert_eq!(runs.len(), 2);
    let file = dir.path().join("set.mcap");
    let id = set.id.to_string();
    let out = common_iarctl(&[
        "experiment",
        "export",
        &id,
        "--db",
        db.to_str().unwrap(),
        "--format",
        "mcap",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let bytes = std::fs::read(&file).unwrap();
    let mut kinds = Vec::new();
    let mut traces: BTreeMap<String, Vec<pb::PositionSample>> = BTreeMap::new();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        let m = m.unwrap();
        let schema = m.channel.schema.as_ref().unwrap();
        assert!(defined_messages(&schema.data).contains(&schema.name));
        if m.channel.topic == "/iar/experiment" {
            assert_eq!(schema.name, "iar.v1.ExperimentEvent");
            let e = pb::ExperimentEvent::decode(&m.data[..]).unwrap();
            assert_eq!(e.set_id, set.id);
            use pb::experiment_event::Event;
            kinds.push(match e.event.unwrap() {
                Event::Started(s) => format!("started {}", s.id),
                Event::Run(r) => {
                    let stored = &runs[r.run as usize - 1];
                    assert_eq!((r.calc_in, r.err_in), (stored.calc_in, stored.err_in));
                    format!("run {}", r.run)
                }
                Event::Summary(s) => format!("summary {}", s.runs),
                Event::Ended(s) => format!("ended {}", s.id),
            });
        } else {
            assert_eq!(schema.name, "iar.v1.PositionBatch");
            let b = pb::PositionBatch::decode(&m.data[..]).unwrap();
            traces
                .entry(m.channel.topic.clone())
                .or_default()
                .extend(b.samples);
        }
    }
    assert_eq!(
        kinds,
        [
            format!("started {id}"),
            "run 1".into(),
            "run 2".into(),
            "summary 2".into(),
            format!("ended {id}")
        ]
    );
    for r in &runs {
        let stored = store.trace(set.id, r.run).unwrap();
        assert!(!stored.is_empty());
        let got = &traces[&format!("/iar/experiment/trace/run_{}", r.run)];
        assert_eq!(got.len(), stored.len());
        for (g, s) in got.iter().zip(&stored) {
            assert_eq!((g.sample_time_s, g.position_in), (s.t_s, s.position_in));
            assert_eq!(
                g.encoder_in,
                s.encoder_in.is_finite().then_some(s.encoder_in)
            );
        }
    }
    // No --out: refused, naming the flag.
    let out = common_iarctl(&[
        "experiment",
        "export",
        &id,
        "--db",
        db.to_str().unwrap(),
        "--format",
        "mcap",
    ]);
    assert_eq!(out.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--out"));
}

/// A reader of another implementation: Python's `mcap` + `mcap-protobuf-support`
/// decode every message of a flight recording (SIGTERM: finished) with the schema
/// data alone, each as the type its schema names. Ignored so that `cargo test --locked`
/// needs no Python packages; `.ci/run` installs them (tests/clients/requirements.txt)
/// and runs it. `IAR_MCAP_PYTHON` names the interpreter.
#[test]
#[ignore = "needs Python's mcap and mcap-protobuf-support (.ci/run installs them)"]
fn python_mcap_protobuf_reads_a_flight_recording() {
    let python = std::env::var("IAR_MCAP_PYTHON").unwrap_or_else(|_| "python3".into());
    let have = std::process::Command::new(&python)
        .args(["-c", "import mcap, mcap_protobuf"])
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        have,
        "{python} lacks mcap / mcap-protobuf-support: pip install -r tests/clients/requirements.txt, or set IAR_MCAP_PYTHON"
    );
    let state = tempfile::tempdir().unwrap();
    let cfg = state.path().join("iard.toml");
    std::fs::write(&cfg, "[rt]\npriority = 0\n[record]\nenabled = true\n").unwrap();
    let port = free_port();
    let addr = format!("http://127.0.0.1:{port}");
    let mut child = Reap(
        std::process::Command::new(env!("CARGO_BIN_EXE_iard"))
            .args(["--web-listen", ""])
            .args(["--config", cfg.to_str().unwrap()])
            .args(["--listen", &format!("127.0.0.1:{port}")])
            .args(["--state-dir", state.path().to_str().unwrap()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let deadline = Instant::now() + Duration::from_secs(120);
    while !common_iarctl(&["--addr", &addr, "status"]).status.success() {
        assert!(Instant::now() < deadline, "iard did not come up");
        std::thread::sleep(Duration::from_millis(200));
    }
    std::thread::sleep(Duration::from_secs(2));
    // SAFETY: a signal to the child this test started.
    unsafe { libc::kill(child.0.id() as i32, libc::SIGTERM) };
    assert!(child.0.wait().unwrap().success());
    let files = recordings(&state.path().join("recordings"));
    assert_eq!(files.len(), 1);
    // Our own reading: the counts the Python reader must give.
    let bytes = std::fs::read(&files[0]).unwrap();
    assert!(
        mcap::Summary::read(&bytes).unwrap().is_some(),
        "SIGTERM finishes the file"
    );
    let mut d = Decoded::default();
    for m in mcap::MessageStream::new(&bytes).unwrap() {
        decode(&m.unwrap(), &mut d);
    }
    let script = r#"
import sys
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory
counts = {}
with open(sys.argv[1], "rb") as f:
    r = make_reader(f, decoder_factories=[DecoderFactory()])
    for schema, channel, message, decoded in r.iter_decoded_messages():
        assert type(decoded).DESCRIPTOR.full_name == schema.name
        counts[channel.topic] = counts.get(channel.topic, 0) + 1
for t in sorted(counts):
    print(t, counts[t])
"#;
    let out = std::process::Command::new(&python)
        .args(["-c", script, files[0].to_str().unwrap()])
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let want: String = d
        .per_topic
        .iter()
        .map(|(t, n)| format!("{t} {n}\n"))
        .collect();
    assert_eq!(String::from_utf8_lossy(&out.stdout), want);
}
