//! Your own scans: PCD (ascii, binary, binary_compressed) and PLY (ascii, binary either byte
//! order) files written by the crates' own writers or by hand in the documented formats, read
//! back into the velodyne layout; and every kind of bad file, refused with its name and reason.

use std::io::Write as _;
use std::path::{Path, PathBuf};

use bevtrack::geometry::PointCloud;
use bevtrack::scan::{list_scans, read_scan};
use pcd_rs::{DataKind, DynRecord, DynWriter, Field, ValueKind, WriterInit};
use ply_rs_bw::ply::{
    Addable, DefaultElement, ElementDef, Encoding, Ply, Property, PropertyDef, PropertyType,
    ScalarType,
};

fn cloud() -> PointCloud {
    PointCloud::new(vec![
        [1.5, -2.25, 0.125, 0.5],
        [10.0, 3.0, -1.7, 0.0],
        [-0.333_333_34, 1e-3, 7.25, 0.99],
        [45.678_9, -12.345_6, 0.987_654_3, 0.25],
    ])
}

pub fn write_pcd(path: &Path, cloud: &PointCloud, kind: DataKind) {
    let schema = vec![
        ("x", ValueKind::F32, 1),
        ("y", ValueKind::F32, 1),
        ("z", ValueKind::F32, 1),
        ("intensity", ValueKind::F32, 1),
    ];
    let mut writer: DynWriter<_> = WriterInit {
        width: cloud.len() as u64,
        height: 1,
        viewpoint: Default::default(),
        data_kind: kind,
        schema: Some(schema.into_iter().collect()),
        version: None,
    }
    .create(path)
    .expect("pcd writer");
    for p in &cloud.points {
        let record = DynRecord(p.iter().map(|v| Field::F32(vec![*v])).collect());
        writer.push(&record).expect("push");
    }
    writer.finish().expect("finish");
}

pub fn write_ply(path: &Path, cloud: &PointCloud, encoding: Encoding) {
    let mut ply = Ply::<DefaultElement>::new();
    ply.header.encoding = encoding;
    let mut vertex = ElementDef::new("vertex".to_string());
    for name in ["x", "y", "z", "intensity"] {
        vertex.properties.add(PropertyDef::new(
            name.to_string(),
            PropertyType::Scalar(ScalarType::Float),
        ));
    }
    ply.header.elements.add(vertex);
    let rows = cloud
        .points
        .iter()
        .map(|p| {
            let mut e = DefaultElement::new();
            for (name, v) in ["x", "y", "z", "intensity"].iter().zip(p) {
                e.insert(name.to_string(), Property::Float(*v));
            }
            e
        })
        .collect();
    ply.payload.insert("vertex".to_string(), rows);
    let mut out = std::fs::File::create(path).expect("create");
    ply_rs_bw::writer::Writer::new()
        .write_ply(&mut out, &mut ply)
        .expect("write ply");
}

fn file(dir: &Path, name: &str, text: &[u8]) -> PathBuf {
    let p = dir.join(name);
    std::fs::File::create(&p)
        .and_then(|mut f| f.write_all(text))
        .expect("write");
    p
}

#[test]
fn pcd_files_of_every_encoding_read_back_the_same_points() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (name, kind) in [
        ("ascii.pcd", DataKind::Ascii),
        ("binary.pcd", DataKind::Binary),
        ("compressed.pcd", DataKind::BinaryCompressed),
    ] {
        let p = dir.path().join(name);
        write_pcd(&p, &cloud(), kind);
        assert_eq!(read_scan(&p, 100).expect(name), cloud(), "{name}");
    }
}

#[test]
fn ply_files_of_every_encoding_read_back_the_same_points() {
    let dir = tempfile::tempdir().expect("tempdir");
    for (name, encoding) in [
        ("ascii.ply", Encoding::Ascii),
        ("le.ply", Encoding::BinaryLittleEndian),
        ("be.ply", Encoding::BinaryBigEndian),
    ] {
        let p = dir.path().join(name);
        write_ply(&p, &cloud(), encoding);
        assert_eq!(read_scan(&p, 100).expect(name), cloud(), "{name}");
    }
}

#[test]
fn hand_written_files_with_other_field_types_and_missing_returns() {
    let dir = tempfile::tempdir().expect("tempdir");
    // An organised cloud (PCL's is_dense false): the NaN point is a missing return, dropped;
    // intensity is a uint8, x/y/z doubles, and a field the tracker does not use sits between.
    let pcd = file(
        dir.path(),
        "organised.pcd",
        b"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z ring intensity\n\
          SIZE 8 8 8 2 1\nTYPE F F F U U\nCOUNT 1 1 1 1 1\nWIDTH 3\nHEIGHT 1\n\
          VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n1.5 2 3 7 200\nnan nan nan 7 0\n-4 5.25 6 8 17\n",
    );
    assert_eq!(
        read_scan(&pcd, 10).expect("pcd").points,
        vec![[1.5, 2.0, 3.0, 200.0], [-4.0, 5.25, 6.0, 17.0]]
    );
    // PLY with no intensity (0 then), a `face` element after the vertices, and doubles.
    let ply = file(
        dir.path(),
        "mesh.ply",
        b"ply\nformat ascii 1.0\ncomment made by hand\nelement vertex 3\nproperty double x\n\
          property double y\nproperty double z\nelement face 1\nproperty list uchar int vertex_indices\n\
          end_header\n0 0 0\n1 0 0\n0 1 0.5\n3 0 1 2\n",
    );
    assert_eq!(
        read_scan(&ply, 10).expect("ply").points,
        vec![
            [0.0, 0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.5, 0.0]
        ]
    );
}

/// `read_scan`'s error for a file with these bytes, which must name the file.
fn error_of(dir: &Path, name: &str, bytes: &[u8], max_points: usize) -> String {
    let p = file(dir, name, bytes);
    let e = read_scan(&p, max_points)
        .expect_err("a bad file is refused")
        .to_string();
    assert!(e.contains(name), "the error names the file: {e}");
    e
}

const PCD_HEADER: &str = "VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\n";

#[test]
fn bad_pcd_files_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let e = error_of(d, "garbage.pcd", b"hello world\n", 10);
    assert!(e.contains("not a readable PCD header"), "{e}");

    let no_z = "VERSION 0.7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nWIDTH 1\nHEIGHT 1\n\
                VIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n1 2\n";
    let e = error_of(d, "noz.pcd", no_z.as_bytes(), 10);
    assert!(e.contains("no 'z' field") && e.contains("x y"), "{e}");

    let many = format!(
        "{PCD_HEADER}WIDTH 1000\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1000\nDATA ascii\n1 2 3\n"
    );
    let e = error_of(d, "many.pcd", many.as_bytes(), 10);
    assert!(
        e.contains("1000 points") && e.contains("limit of 10"),
        "{e}"
    );

    let mut truncated =
        format!("{PCD_HEADER}WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary\n")
            .into_bytes();
    truncated.extend_from_slice(&[0u8; 20]);
    let e = error_of(d, "short.pcd", &truncated, 10);
    assert!(e.contains("20 bytes") && e.contains("need 24"), "{e}");

    // A compressed section claiming 4 GB: refused before anything is allocated for it.
    let mut huge = format!(
        "{PCD_HEADER}WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\nDATA binary_compressed\n"
    )
    .into_bytes();
    huge.extend_from_slice(&u32::MAX.to_le_bytes());
    huge.extend_from_slice(&24u32.to_le_bytes());
    let e = error_of(d, "huge.pcd", &huge, 10);
    assert!(e.contains("claims 4294967295 compressed bytes"), "{e}");

    let ascii_short = format!(
        "{PCD_HEADER}WIDTH 3\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 3\nDATA ascii\n1 2 3\n"
    );
    let e = error_of(d, "fewer.pcd", ascii_short.as_bytes(), 10);
    assert!(e.contains("point") || e.contains("declares 3"), "{e}");

    let inf = format!(
        "{PCD_HEADER}WIDTH 1\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 1\nDATA ascii\n1 inf 3\n"
    );
    let e = error_of(d, "inf.pcd", inf.as_bytes(), 10);
    assert!(e.contains("non-finite"), "{e}");
}

#[test]
fn bad_ply_files_are_refused_with_the_reason() {
    let dir = tempfile::tempdir().expect("tempdir");
    let d = dir.path();
    let e = error_of(d, "garbage.ply", b"not a ply\n", 10);
    assert!(e.contains("not a readable PLY header"), "{e}");

    let no_vertex = b"ply\nformat ascii 1.0\nelement point 1\nproperty float x\nend_header\n1\n";
    let e = error_of(d, "novertex.ply", no_vertex, 10);
    assert!(
        e.contains("no 'vertex' element") && e.contains("point"),
        "{e}"
    );

    let no_z = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n";
    let e = error_of(d, "noz.ply", no_z, 10);
    assert!(
        e.contains("no scalar 'z' property") && e.contains("x y"),
        "{e}"
    );

    let many = b"ply\nformat binary_little_endian 1.0\nelement vertex 4000000000\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    let e = error_of(d, "many.ply", many, 10);
    assert!(
        e.contains("4000000000 points") && e.contains("limit of 10"),
        "{e}"
    );

    let faces_first = b"ply\nformat ascii 1.0\nelement face 99\nproperty list uchar int vertex_indices\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n";
    let e = error_of(d, "faces.ply", faces_first, 10);
    assert!(
        e.contains("element 'face' before the points has 99 entries"),
        "{e}"
    );

    let mut short = b"ply\nformat binary_little_endian 1.0\nelement vertex 2\nproperty float x\nproperty float y\nproperty float z\nend_header\n".to_vec();
    short.extend_from_slice(&[0u8; 14]);
    let e = error_of(d, "short.ply", &short, 10);
    assert!(e.contains("element 'vertex'"), "{e}");
}

#[test]
fn a_folder_lists_its_scans_in_name_order() {
    let dir = tempfile::tempdir().expect("tempdir");
    for i in [2, 0, 10, 1] {
        write_pcd(
            &dir.path().join(format!("{i:06}.pcd")),
            &cloud(),
            DataKind::Binary,
        );
    }
    let names: Vec<String> = list_scans(dir.path())
        .expect("scans")
        .iter()
        .map(|p| p.file_name().unwrap().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        names,
        ["000000.pcd", "000001.pcd", "000002.pcd", "000010.pcd"]
    );
}

/// Valid files of every encoding, as bytes, for the mutation test.
fn valid_files() -> Vec<(&'static str, Vec<u8>)> {
    let dir = tempfile::tempdir().expect("tempdir");
    let mut files = Vec::new();
    for (name, kind) in [
        ("a.pcd", DataKind::Ascii),
        ("b.pcd", DataKind::Binary),
        ("c.pcd", DataKind::BinaryCompressed),
    ] {
        let p = dir.path().join(name);
        write_pcd(&p, &cloud(), kind);
        files.push((name, std::fs::read(&p).expect("read")));
    }
    for (name, encoding) in [
        ("a.ply", Encoding::Ascii),
        ("b.ply", Encoding::BinaryLittleEndian),
    ] {
        let p = dir.path().join(name);
        write_ply(&p, &cloud(), encoding);
        files.push((name, std::fs::read(&p).expect("read")));
    }
    files
}

proptest::proptest! {
    #![proptest_config(proptest::prelude::ProptestConfig::with_cases(256))]

    /// A damaged file (bytes overwritten, the end cut off) is read or refused with its name,
    /// never a panic, and never more points than the limit.
    #[test]
    fn damaged_files_are_read_or_refused_never_a_panic(
        which in 0usize..5,
        edits in proptest::collection::vec((0usize..4096, proptest::prelude::any::<u8>()), 0..6),
        cut in 0usize..4096,
    ) {
        let (name, mut bytes) = valid_files().swap_remove(which);
        for (at, byte) in edits {
            let n = bytes.len();
            bytes[at % n] = byte;
        }
        bytes.truncate(bytes.len() - cut % bytes.len().max(1));
        let dir = tempfile::tempdir().expect("tempdir");
        let p = dir.path().join(name);
        std::fs::write(&p, &bytes).expect("write");
        match read_scan(&p, 8) {
            Ok(c) => proptest::prop_assert!(c.len() <= 8),
            Err(e) => proptest::prop_assert!(e.to_string().contains(name), "{e}"),
        }
    }
}
