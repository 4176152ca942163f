//! Raw accelerometer blocks as protobuf `shaker.AccelBlock`: ADC codes as int16 byte planes,
//! every sample bit-exact.

/// `shaker.AccelBlock` as written (protobuf, proto3):
///
/// ```proto
/// syntax = "proto3";
/// package shaker;
/// message AccelBlock {
///   double t0_s = 1;            // first sample, on the rig's clock, s
///   double sample_rate_hz = 2;
///   uint32 sample_count = 3;
///   double lsb_g = 4;           // samples_g[i] = code[i] * lsb_g, exactly
///   bytes codes_i16_planes = 5; // int16 codes: all low bytes, then all high bytes
///   repeated double samples_g = 6; // instead of codes, when samples are off an int16 grid
/// }
/// ```
///
/// ADC samples are whole multiples of the converter's step, so the codes keep every sample
/// exactly; the two byte planes compress better than interleaved bytes (the high bytes follow
/// the drive slowly, the low bytes carry the noise).
#[derive(Clone, PartialEq, prost::Message)]
pub struct AccelBlockProto {
    #[prost(double, tag = "1")]
    pub t0_s: f64,
    #[prost(double, tag = "2")]
    pub sample_rate_hz: f64,
    #[prost(uint32, tag = "3")]
    pub sample_count: u32,
    #[prost(double, tag = "4")]
    pub lsb_g: f64,
    #[prost(bytes = "vec", tag = "5")]
    pub codes_i16_planes: Vec<u8>,
    #[prost(double, repeated, tag = "6")]
    pub samples_g: Vec<f64>,
}

/// The FileDescriptorSet of [`AccelBlockProto`] (the MCAP schema of `/accel`).
pub fn accel_descriptor_set() -> Vec<u8> {
    use prost::Message as _;
    use prost_types::field_descriptor_proto::{Label, Type};
    use prost_types::{DescriptorProto, FieldDescriptorProto, FileDescriptorProto};
    let field = |name: &str, number: i32, ty: Type, label: Label| FieldDescriptorProto {
        name: Some(name.into()),
        number: Some(number),
        label: Some(label as i32),
        r#type: Some(ty as i32),
        json_name: Some(name.into()),
        ..Default::default()
    };
    let set = prost_types::FileDescriptorSet {
        file: vec![FileDescriptorProto {
            name: Some("shaker/AccelBlock.proto".into()),
            package: Some("shaker".into()),
            syntax: Some("proto3".into()),
            message_type: vec![DescriptorProto {
                name: Some("AccelBlock".into()),
                field: vec![
                    field("t0_s", 1, Type::Double, Label::Optional),
                    field("sample_rate_hz", 2, Type::Double, Label::Optional),
                    field("sample_count", 3, Type::Uint32, Label::Optional),
                    field("lsb_g", 4, Type::Double, Label::Optional),
                    field("codes_i16_planes", 5, Type::Bytes, Label::Optional),
                    field("samples_g", 6, Type::Double, Label::Repeated),
                ],
                ..Default::default()
            }],
            ..Default::default()
        }],
    };
    set.encode_to_vec()
}

/// The samples as int16 codes of a step `lsb`, if every one is exactly `code * lsb`.
pub(super) fn codes_on_grid(samples: &[f64], lsb: f64) -> Option<Vec<i16>> {
    if !(lsb.is_finite() && lsb > 0.0) {
        return None;
    }
    samples
        .iter()
        .map(|&x| {
            let c = (x / lsb).round();
            let ok = (-32768.0..=32767.0).contains(&c) && (c * lsb).to_bits() == x.to_bits();
            ok.then_some(c as i16)
        })
        .collect()
}

/// Finds the ADC step of a block: the full scale's 2^-b steps first (b = 8..16, the coarsest
/// that fits), else the smallest step between samples (or a fraction of it); None if the
/// samples are on no int16 grid.
pub(super) fn find_grid(samples: &[f64], full_scale_g: Option<f64>) -> Option<(f64, Vec<i16>)> {
    if let Some(fs) = full_scale_g.filter(|f| f.is_finite() && *f > 0.0) {
        for bits in 8..=16 {
            let lsb = 2.0 * fs / f64::from(1u32 << bits);
            if let Some(c) = codes_on_grid(samples, lsb) {
                return Some((lsb, c));
            }
        }
    }
    let step = samples
        .windows(2)
        .map(|w| (w[1] - w[0]).abs())
        .chain(samples.iter().map(|x| x.abs()))
        .filter(|d| *d > 0.0)
        .fold(f64::INFINITY, f64::min);
    if step.is_infinite() {
        // All zero (or empty): the codes are zeros on any step.
        return codes_on_grid(samples, 1.0).map(|c| (1.0, c));
    }
    (1..=4).find_map(|k| {
        let lsb = step / f64::from(k);
        codes_on_grid(samples, lsb).map(|c| (lsb, c))
    })
}

/// Encodes an accelerometer block (every sample, bit-exact).
pub fn encode_accel(block: &shaker_drivers::AccelBlock, full_scale_g: Option<f64>) -> Vec<u8> {
    use prost::Message as _;
    let n = block.samples_g.len();
    let mut m = AccelBlockProto {
        t0_s: block.t0_s,
        sample_rate_hz: block.sample_rate_hz,
        sample_count: n as u32,
        ..Default::default()
    };
    match find_grid(&block.samples_g, full_scale_g) {
        Some((lsb, codes)) => {
            m.lsb_g = lsb;
            let mut planes = vec![0u8; 2 * n];
            for (i, c) in codes.iter().enumerate() {
                let [lo, hi] = c.to_le_bytes();
                planes[i] = lo;
                planes[n + i] = hi;
            }
            m.codes_i16_planes = planes;
        }
        None => m.samples_g = block.samples_g.clone(),
    }
    m.encode_to_vec()
}

/// Decodes an `/accel` message back into its samples.
pub fn decode_accel(bytes: &[u8]) -> Result<(AccelBlockProto, Vec<f64>), String> {
    use prost::Message as _;
    let m = AccelBlockProto::decode(bytes).map_err(|e| e.to_string())?;
    let n = m.sample_count as usize;
    let samples = if m.codes_i16_planes.is_empty() && n > 0 {
        m.samples_g.clone()
    } else {
        if m.codes_i16_planes.len() != 2 * n {
            return Err(format!(
                "{} code bytes for {n} samples",
                m.codes_i16_planes.len()
            ));
        }
        (0..n)
            .map(|i| {
                let c = i16::from_le_bytes([m.codes_i16_planes[i], m.codes_i16_planes[n + i]]);
                f64::from(c) * m.lsb_g
            })
            .collect()
    };
    Ok((m, samples))
}
