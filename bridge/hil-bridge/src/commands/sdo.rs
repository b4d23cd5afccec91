//! `hil-bridge sdo`: read or write one object of one node by SDO (expedited or segmented).

use std::time::Duration;

use bridge::canopen::{BusConfig, NodeId, PdoMapping};

use super::Outcome;

#[derive(clap::Args)]
pub struct Args {
    #[command(flatten)]
    bus: bridge::cli::BusArgs,
    /// read or write
    op: String,
    /// INDEX:SUBINDEX, e.g. 0x6041:0
    object: String,
    /// The value to write (numbers decimal or 0x-hex).
    value: Option<String>,
    #[arg(long, value_parser = node_id)]
    node: NodeId,
    /// How to write the value, or show the read one (read: numbers up to 4 bytes, text beyond).
    #[arg(long, value_enum)]
    r#type: Option<SdoType>,
    /// How long to wait for each answer (ms).
    #[arg(long, default_value_t = 500, value_parser = clap::value_parser!(u64).range(1..=60_000))]
    timeout_ms: u64,
}

pub fn main(a: Args) -> Outcome {
    let node = a.node;
    let (index, subindex) = parse_object(&a.object)?;
    let write = match (a.op.as_str(), &a.value) {
        ("read", None) => None,
        ("read", Some(v)) => return Err(format!("read takes no value (got {v:?})")),
        ("write", Some(v)) => Some(encode_value(v, a.r#type.ok_or("write: give --type (u8, u16, u32, i8, i16, i32 or string)")?)?),
        ("write", None) => return Err("write: give the value to write".into()),
        (other, _) => return Err(format!("{other:?}: expected read or write")),
    };
    let config = BusConfig::new(vec![node], &PdoMapping::default()).map_err(|e| e.to_string())?;
    let mut transport = super::open_bus(&a.bus)?;
    let mut client = bridge::sdo_client::SdoClient::new(&config, Duration::from_millis(a.timeout_ms));
    match write {
        None => {
            let data = client.upload_bytes(transport.as_mut(), node, index, subindex).map_err(|e| e.to_string())?;
            println!("node {} {index:#06x}:{subindex} = {}", node.get(), describe_value(&data, a.r#type));
        }
        Some(data) => {
            client.download(transport.as_mut(), node, index, subindex, &data).map_err(|e| e.to_string())?;
            println!("node {} {index:#06x}:{subindex} written ({} bytes)", node.get(), data.len());
        }
    }
    Ok(())
}

/// clap value parser of `--node`.
fn node_id(text: &str) -> Result<NodeId, String> {
    let n: u8 = text.parse().map_err(|_| format!("{text:?} is not a node id"))?;
    NodeId::new(n).map_err(|e| e.to_string())
}

/// The type an SDO value is read or written as.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
enum SdoType {
    U8,
    U16,
    U32,
    I8,
    I16,
    I32,
    String,
}

/// `0x6041:0` (index hex, with or without 0x; sub-index decimal or 0x-hex).
fn parse_object(text: &str) -> Result<(u16, u8), String> {
    let bad = || format!("object {text:?}: expected INDEX:SUBINDEX, e.g. 0x6041:0");
    let (index, sub) = text.split_once(':').ok_or_else(bad)?;
    let index = u16::from_str_radix(index.trim_start_matches("0x").trim_start_matches("0X"), 16).map_err(|_| bad())?;
    let sub = match sub.strip_prefix("0x").or_else(|| sub.strip_prefix("0X")) {
        Some(h) => u8::from_str_radix(h, 16),
        None => sub.parse::<u8>(),
    }
    .map_err(|_| bad())?;
    Ok((index, sub))
}

/// The bytes of `value` as `kind` (little-endian), range-checked.
fn encode_value(value: &str, kind: SdoType) -> Result<Vec<u8>, String> {
    let number = |lo: i64, hi: i64| -> Result<i64, String> {
        let v = match value.strip_prefix("0x").or_else(|| value.strip_prefix("0X")) {
            Some(h) => i64::from_str_radix(h, 16),
            None => value.parse::<i64>(),
        }
        .map_err(|_| format!("value {value:?}: not a number"))?;
        if v < lo || v > hi {
            return Err(format!("value {value}: outside {lo}..={hi} for {kind:?}"));
        }
        Ok(v)
    };
    Ok(match kind {
        SdoType::U8 => vec![number(0, 0xFF)? as u8],
        SdoType::U16 => (number(0, 0xFFFF)? as u16).to_le_bytes().to_vec(),
        SdoType::U32 => (number(0, 0xFFFF_FFFF)? as u32).to_le_bytes().to_vec(),
        SdoType::I8 => vec![number(-128, 127)? as i8 as u8],
        SdoType::I16 => (number(-32768, 32767)? as i16).to_le_bytes().to_vec(),
        SdoType::I32 => (number(i32::MIN as i64, i32::MAX as i64)? as i32).to_le_bytes().to_vec(),
        SdoType::String => value.as_bytes().to_vec(),
    })
}

/// An uploaded value in words: the number (hex and decimal, signed when asked) or the text.
fn describe_value(data: &[u8], kind: Option<SdoType>) -> String {
    let is_text = matches!(kind, Some(SdoType::String)) || (kind.is_none() && data.len() > 4);
    if is_text {
        return format!("{:?} ({} bytes)", String::from_utf8_lossy(data), data.len());
    }
    let mut b = [0u8; 4];
    b[..data.len().min(4)].copy_from_slice(&data[..data.len().min(4)]);
    let unsigned = u32::from_le_bytes(b);
    let signed = match kind {
        Some(SdoType::I8) => Some(unsigned as u8 as i8 as i64),
        Some(SdoType::I16) => Some(unsigned as u16 as i16 as i64),
        Some(SdoType::I32) => Some(unsigned as i32 as i64),
        _ => None,
    };
    let width = data.len().max(1) * 2;
    match signed {
        Some(v) => format!("{v} (0x{unsigned:0width$X}, {} bytes)", data.len()),
        None => format!("0x{unsigned:0width$X} ({unsigned}, {} bytes)", data.len()),
    }
}
