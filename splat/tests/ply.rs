//! The 3DGS PLY reader and writer: write → read is the identity (SH degree 0 and 1); a file
//! written by hand from the format (ASCII, properties reordered, extra properties and elements,
//! other scalar types) reads with the right values; bad files give clear errors.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use splat::gaussians::Gaussians;
use splat::ply;

fn sample(degree: u32) -> Gaussians {
    let mut g = Gaussians {
        sh_degree: degree,
        ..Default::default()
    };
    for i in 0..5 {
        let f = i as f32;
        g.push(
            [f, -f, 0.5 * f],
            [-3.0 + 0.1 * f; 3],
            [1.0, 0.1 * f, 0.0, -0.2],
            0.3 * f - 1.0,
            [0.2, 0.4, 0.6 + 0.01 * f],
        );
    }
    // Distinct higher coefficients so their order is checked.
    let sl = g.sh_len();
    for i in 0..5 {
        for k in 3..sl {
            g.sh[i * sl + k] = (i * 100 + k) as f32;
        }
    }
    g
}

#[test]
fn write_then_read_is_the_identity() {
    for degree in [0, 1, 3] {
        let g = sample(degree);
        let back = ply::read(&ply::write(&g)).unwrap();
        assert_eq!(back, g, "degree {degree}");
    }
}

#[test]
fn higher_coefficients_are_channel_major_in_the_file() {
    // f_rest_{c·M + k−1} holds coefficient k of channel c (M = 3 for degree 1).
    let g = sample(1);
    let bytes = ply::write(&g);
    let text_end = bytes.windows(10).position(|w| w == b"end_header").unwrap() + 11;
    let header = std::str::from_utf8(&bytes[..text_end]).unwrap();
    let names: Vec<&str> = header
        .lines()
        .filter_map(|l| l.strip_prefix("property float "))
        .collect();
    let idx = names.iter().position(|n| *n == "f_rest_4").unwrap(); // c = 1, k = 2
    let row = &bytes[text_end..text_end + 4 * names.len()];
    let v = f32::from_le_bytes(row[4 * idx..4 * idx + 4].try_into().unwrap());
    assert_eq!(v, g.sh[3 * 2 + 1]);
}

#[test]
fn hand_written_ascii_file_reads() {
    let text = "ply
format ascii 1.0
comment written by hand: reordered properties, an extra colour, a face element
element vertex 2
property float rot_0
property float rot_1
property float rot_2
property float rot_3
property double x
property float y
property float z
property uchar red
property float f_dc_0
property float f_dc_1
property float f_dc_2
property float opacity
property float scale_0
property float scale_1
property float scale_2
element face 0
property list uchar int vertex_indices
end_header
1 0 0 0  1.5 2 3  255  0.1 0.2 0.3  0.7  -2 -3 -4
0.5 0.5 0.5 0.5  -1 0 1  0  0 0 0  -0.7  0 0 0
";
    let g = ply::read(text.as_bytes()).unwrap();
    assert_eq!(g.len(), 2);
    assert_eq!(g.sh_degree, 0);
    assert_eq!(g.means[0], [1.5, 2.0, 3.0]);
    assert_eq!(g.rotations[1], [0.5; 4]);
    assert_eq!(g.log_scales[0], [-2.0, -3.0, -4.0]);
    assert_eq!(g.opacity_logits, vec![0.7, -0.7]);
    assert_eq!(&g.sh[..3], &[0.1, 0.2, 0.3]);
}

#[test]
fn bad_files_are_refused_clearly() {
    let good = ply::write(&sample(0));
    let truncated = &good[..good.len() - 10];
    let e = ply::read(truncated).unwrap_err().to_string();
    assert!(e.contains("ends after 4 of 5 vertices"), "{e}");
    let end = good.windows(10).position(|w| w == b"end_header").unwrap();
    let text = String::from_utf8_lossy(&good[..end])
        .replace("property float opacity", "property float opacityX");
    let mut bad = text.into_bytes();
    bad.extend(&good[end..]);
    let e = ply::read(&bad).unwrap_err().to_string();
    assert!(e.contains("missing property `opacity`"), "{e}");
    let e = ply::read(b"not a ply").unwrap_err().to_string();
    assert!(e.contains("end_header") || e.contains("ply"), "{e}");
    let be =
        String::from_utf8_lossy(&good).replacen("binary_little_endian", "binary_big_endian", 1);
    assert!(
        ply::read(be.as_bytes())
            .unwrap_err()
            .to_string()
            .contains("not supported")
    );
}

#[test]
fn a_header_claiming_more_vertices_than_the_file_holds_is_refused_without_reserving_them() {
    // 10^15 vertices of 17 floats would be 68 PB: the reader must refuse from the file's size,
    // not try to reserve the rows first.
    let mut props = String::new();
    for p in [
        "x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1", "scale_2",
        "rot_0", "rot_1", "rot_2", "rot_3",
    ] {
        props += &format!("property float {p}\n");
    }
    for format in ["binary_little_endian", "ascii"] {
        let text = format!(
            "ply\nformat {format} 1.0\nelement vertex 1000000000000000\n{props}end_header\n0 0 0 0 0 0 0 0 0 0 1 0 0 0\n"
        );
        let e = splat::ply::read(text.as_bytes()).unwrap_err().to_string();
        assert!(
            e.contains("file ends") || e.contains("overflow"),
            "{format}: {e}"
        );
    }
}
