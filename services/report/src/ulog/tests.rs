//! The encoder, the chunk writer and the parser against each other.

use std::io;

use super::*;

fn demo() -> (Format, Vec<u8>) {
    let f = Format::new(
        "demo",
        &[
            (FieldType::U32, 0, "flags"),
            (FieldType::F64, 3, "x"),
            (FieldType::U16, 2, "pwm"),
            (FieldType::F32, 0, "y"),
            (FieldType::U8, 0, "k"),
        ],
    );
    let mut e = Encoder::default();
    e.header(1_000);
    e.flag_bits();
    e.format(&f);
    e.info_str("sys_name", "quadctl");
    e.info_i32("time_ref_utc", 0);
    e.param_f32("ATT_PD_ALPHA", 4.5);
    e.add_logged(0, 0, "demo");
    for i in 0..5u64 {
        e.begin_row(0);
        e.u64(1_000 + i)
            .u32(i as u32)
            .f64s(&[i as f64 * 0.1, -1.0, 1e-9])
            .u16s(&[971, 2062])
            .f32s(&[0.5])
            .u8(7);
        assert_eq!(e.end_row(), 2 + f.size());
    }
    e.param_f32("ATT_PD_ALPHA", 9.0);
    e.logging(level::WARNING, 1_004, "armed");
    e.sync();
    (f, e.take())
}

#[test]
fn header_flag_bits_and_definitions_follow_the_spec() {
    let (f, b) = demo();
    assert_eq!(&b[..8], &[0x55, 0x4c, 0x6f, 0x67, 0x01, 0x12, 0x35, 0x01]);
    assert_eq!(u64::from_le_bytes(b[8..16].try_into().unwrap()), 1_000);
    // the flag-bits message comes first and is 40 bytes long
    assert_eq!((u16::from_le_bytes([b[16], b[17]]), b[18]), (40, b'B'));
    assert_eq!(
        f.definition(),
        "demo:uint64_t timestamp;uint32_t flags;double[3] x;uint16_t[2] pwm;float y;uint8_t k;"
    );
    assert_eq!(f.size(), 8 + 4 + 24 + 4 + 4 + 1);
}

#[test]
fn written_rows_read_back_exactly() {
    let (_, b) = demo();
    let log = parse(&b).unwrap();
    assert_eq!(log.start_timestamp_us, 1_000);
    assert_eq!(log.info["sys_name"], "quadctl");
    assert_eq!(log.info["time_ref_utc"], "0");
    assert_eq!(log.initial_params["ATT_PD_ALPHA"], 4.5);
    assert_eq!(
        log.changed_params,
        vec![(1_004, "ATT_PD_ALPHA".into(), 9.0)]
    );
    let t = log.topic("demo").unwrap();
    assert_eq!(t.len(), 5);
    assert_eq!(
        t.columns,
        [
            "timestamp",
            "flags",
            "x[0]",
            "x[1]",
            "x[2]",
            "pwm[0]",
            "pwm[1]",
            "y",
            "k"
        ]
    );
    assert_eq!(
        t.column("timestamp").unwrap(),
        &[1000.0, 1001.0, 1002.0, 1003.0, 1004.0]
    );
    assert_eq!(t.column("x[0]").unwrap()[3], 0.30000000000000004);
    assert_eq!(t.column("x[2]").unwrap()[0], 1e-9);
    assert_eq!(t.column("pwm[1]").unwrap()[4], 2062.0);
    assert_eq!(t.column("k").unwrap()[2], 7.0);
    assert_eq!(log.messages, vec![(b'4', 1_004, "armed".to_string())]);
    assert_eq!(log.truncated_bytes, 0);
}

#[test]
fn a_truncated_file_keeps_the_whole_rows() {
    let (_, b) = demo();
    let cut = &b[..b.len() - 30];
    let log = parse(cut).unwrap();
    assert!(log.truncated_bytes > 0);
    assert!(log.topic("demo").unwrap().len() >= 4);
    assert!(matches!(
        parse(b"not a ulog file at all"),
        Err(UlogError::Magic)
    ));
}

/// Fails the appends whose numbers are in `fail`.
struct Flaky {
    data: Vec<u8>,
    n: usize,
    fail: Vec<usize>,
}

impl Storage for Flaky {
    fn append(&mut self, bytes: &[u8]) -> io::Result<()> {
        self.n += 1;
        if self.fail.contains(&self.n) {
            // half a chunk reaches the disk before the error
            self.data.extend_from_slice(&bytes[..bytes.len() / 2]);
            return Err(io::Error::other("No space left on device"));
        }
        self.data.extend_from_slice(bytes);
        Ok(())
    }
    fn rollback(&mut self, len: u64) -> io::Result<()> {
        self.data.truncate(len as usize);
        Ok(())
    }
    fn finish(&mut self) -> io::Result<()> {
        Ok(())
    }
}

fn chunks() -> (Chunk, Vec<Chunk>) {
    let f = Format::new("t", &[(FieldType::U32, 0, "i")]);
    let mut e = Encoder::default();
    e.header(0);
    e.flag_bits();
    e.format(&f);
    e.add_logged(0, 0, "t");
    let defs = Chunk {
        bytes: e.take(),
        definitions: true,
        ..Chunk::default()
    };
    let data = (0..6u32)
        .map(|c| {
            for i in 0..10 {
                e.begin_row(0);
                let n = c * 10 + i;
                e.u64(1000 * n as u64).u32(n);
                e.end_row();
            }
            Chunk {
                bytes: e.take(),
                first_us: 10_000 * c as u64,
                last_us: 10_000 * c as u64 + 9_000,
                definitions: false,
            }
        })
        .collect();
    (defs, data)
}

#[test]
fn write_errors_lose_whole_chunks_and_mark_a_dropout() {
    let (defs, data) = chunks();
    // appends: 1 defs, 2–7 data; the 3rd and 4th (data chunks 1 and 2) fail
    let mut w = ChunkWriter::new(Flaky {
        data: vec![],
        n: 0,
        fail: vec![3, 4],
    });
    assert!(w.write(&defs));
    let ok: Vec<bool> = data.iter().map(|c| w.write(c)).collect();
    assert_eq!(ok, [true, false, false, true, true, true]);
    assert_eq!((w.stats.chunks_lost, w.stats.write_errors), (2, 2));
    assert_eq!(w.stats.dropouts_marked, 1);
    let log = parse(&w.into_storage().data).unwrap();
    assert_eq!(log.truncated_bytes, 0, "rolled back: no half rows");
    let i = log.topic("t").unwrap().column("i").unwrap().to_vec();
    let expect: Vec<f64> = (0..10).chain(30..60).map(|v| v as f64).collect();
    assert_eq!(i, expect);
    // chunks 1–2 spanned 10 ms … 29 ms of flight time
    assert_eq!(log.dropouts_ms, vec![19]);
}

#[test]
fn definitions_that_failed_are_written_before_the_next_chunk() {
    let (defs, data) = chunks();
    let mut w = ChunkWriter::new(Flaky {
        data: vec![],
        n: 0,
        fail: vec![1],
    });
    assert!(!w.write(&defs));
    assert!(w.write(&data[0]));
    let log = parse(&w.into_storage().data).unwrap();
    assert_eq!(log.topic("t").unwrap().len(), 10);
}

#[test]
fn csv_export_names_files_like_ulog2csv() {
    let (_, b) = demo();
    let log = parse(&b).unwrap();
    let dir = std::env::temp_dir().join(format!("ulog-csv-{}", std::process::id()));
    let files = export_csv(&log, &dir, "flight").unwrap();
    let demo = std::fs::read_to_string(dir.join("flight_demo_0.csv")).unwrap();
    let mut lines = demo.lines();
    assert_eq!(
        lines.next(),
        Some("timestamp,flags,x[0],x[1],x[2],pwm[0],pwm[1],y,k")
    );
    assert_eq!(lines.next(), Some("1000,0,0,-1,0.000000001,971,2062,0.5,7"));
    assert_eq!(files.len(), 2);
    let _ = std::fs::remove_dir_all(dir);
}

#[test]
fn streamed_row_counts_match_the_whole_file_read_and_see_a_cut_tail() {
    let (_, b) = demo();
    let dir = std::env::temp_dir().join(format!("ulog-count-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("demo.ulg");
    std::fs::write(&p, &b).unwrap();
    let c = count_rows(&p).unwrap();
    assert_eq!(
        c.rows.get("demo"),
        Some(&(parse(&b).unwrap().topics[0].len() as u64))
    );
    assert_eq!(c.rows["demo"], 5);
    assert_eq!(c.truncated_bytes, 0);
    assert_eq!(
        (c.first_timestamp_us, c.last_timestamp_us),
        (Some(1_000), Some(1_004))
    );
    // A row cut in half: four whole rows, the rest counted as truncated.
    let cut = &b[..b.len() - 30];
    std::fs::write(&p, cut).unwrap();
    let c = count_rows(&p).unwrap();
    assert!(c.rows["demo"] <= 5 && c.truncated_bytes > 0, "{c:?}");
    assert_eq!(c.last_timestamp_us, Some(999 + c.rows["demo"]));
    assert_eq!(
        c.truncated_bytes,
        parse(cut).unwrap().truncated_bytes as u64
    );
    std::fs::write(&p, b"not a log at all").unwrap();
    assert!(matches!(count_rows(&p), Err(UlogError::Magic)));
    let _ = std::fs::remove_dir_all(&dir);
}
