//! A log of what the emulator received, one message a line (`tcp HEX` or `udp HEX`),
//! to compare two clients byte for byte.

use std::io::Write;
use std::path::Path;

pub struct PacketLog {
    out: std::io::BufWriter<std::fs::File>,
}

impl PacketLog {
    pub fn create(path: &Path) -> std::io::Result<Self> {
        Ok(Self { out: std::io::BufWriter::new(std::fs::File::create(path)?) })
    }

    pub fn record(&mut self, channel: &str, bytes: &[u8]) {
        let _ = write!(self.out, "{channel} ");
        for b in bytes {
            let _ = write!(self.out, "{b:02x}");
        }
        let _ = writeln!(self.out);
        let _ = self.out.flush();
    }
}
