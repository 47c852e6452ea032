//! Zip archives from untrusted bytes, with caps checked before any entry is read, and the plain
//! stored-entry archives the export writes. SB3's `model.save()` and `torch.save` store their
//! entries; a model re-zipped by hand (`zip`, a file manager) has them deflated, so deflate is read
//! too, and nothing else. An entry is inflated only if its declared size is under the cap, and
//! never past what it declared, so a header that lies cannot make it inflate further.
//!
//! An SB3 model is a zip (`data`, `policy.pth`, ...) and `policy.pth` is itself a zip (PyTorch's
//! format), so both readers go through here.

use std::io::{Cursor, Read, Write};

use zip::write::SimpleFileOptions;
use zip::{CompressionMethod, ZipArchive, ZipWriter};

use super::Sb3Error;

/// Largest archive accepted at all. The largest SB3 LunarLander models (rl-zoo's 256x256 DQN with
/// its target net and Adam state) are a few MB.
pub const MAX_ARCHIVE_BYTES: usize = 64 << 20;
/// Most entries in one archive: SB3 writes 6, PyTorch 6 plus one per tensor.
pub const MAX_ENTRIES: usize = 1024;
/// Largest uncompressed size of one entry, checked against the declared size before inflating
/// and again while reading (a header may lie).
pub const MAX_ENTRY_BYTES: u64 = 32 << 20;
/// Largest total of all entries read from one archive.
pub const MAX_TOTAL_BYTES: u64 = 64 << 20;

pub struct Archive<'a> {
    zip: ZipArchive<Cursor<&'a [u8]>>,
    /// What the archive is, for messages (`the model zip`, `policy.pth`).
    what: &'static str,
    names: Vec<String>,
    read_so_far: u64,
}

impl<'a> Archive<'a> {
    pub fn open(bytes: &'a [u8], what: &'static str) -> Result<Self, Sb3Error> {
        if bytes.len() > MAX_ARCHIVE_BYTES {
            return Err(Sb3Error::Archive(format!(
                "{what} is {} bytes; at most {MAX_ARCHIVE_BYTES} are read",
                bytes.len()
            )));
        }
        if !bytes.starts_with(b"PK") {
            return Err(Sb3Error::NotSb3(format!("{what} is not a zip archive (it does not start with `PK`)")));
        }
        let zip = ZipArchive::new(Cursor::new(bytes))
            .map_err(|e| Sb3Error::Archive(format!("{what} is not a readable zip archive: {e}")))?;
        if zip.len() > MAX_ENTRIES {
            return Err(Sb3Error::Archive(format!("{what} has {} entries; at most {MAX_ENTRIES} are read", zip.len())));
        }
        let names = zip.file_names().map(|n| n.map(|n| n.into_owned())).collect::<Result<Vec<_>, _>>();
        let names = names.map_err(|e| Sb3Error::Archive(format!("{what}: an entry name is unreadable: {e}")))?;
        Ok(Self { zip, what, names, read_so_far: 0 })
    }

    pub fn names(&self) -> &[String] {
        &self.names
    }

    pub fn contains(&self, name: &str) -> bool {
        self.names.iter().any(|n| n == name)
    }

    /// The uncompressed bytes of entry `name`, or `None` if there is none.
    pub fn read(&mut self, name: &str) -> Result<Option<Vec<u8>>, Sb3Error> {
        if !self.contains(name) {
            return Ok(None);
        }
        let what = self.what;
        let bad = |reason: String| Sb3Error::Archive(format!("{what}, entry `{name}`: {reason}"));
        let index = self.zip.index_for_name(name).ok_or_else(|| bad("not found".into()))?;
        // Method and declared size come from the raw entry, before a decompressor exists.
        let (method, declared) = {
            let raw = self.zip.by_index_raw(index).map_err(|e| bad(e.to_string()))?;
            (raw.compression(), raw.size())
        };
        if !matches!(method, CompressionMethod::Stored | CompressionMethod::Deflated) {
            return Err(bad(format!(
                "compressed with {method}; only stored entries (as SB3's model.save() writes them) and deflated ones are read: re-zip with `zip -0` or plain `zip`"
            )));
        }
        if declared > MAX_ENTRY_BYTES {
            return Err(bad(format!(
                "declares {declared} bytes uncompressed; entries above {MAX_ENTRY_BYTES} bytes are refused before inflating (a zip bomb?)"
            )));
        }
        if self.read_so_far + declared > MAX_TOTAL_BYTES {
            return Err(bad(format!("the entries read add up to more than {MAX_TOTAL_BYTES} bytes")));
        }
        let mut file = self.zip.by_index(index).map_err(|e| bad(e.to_string()))?;
        let mut out = Vec::with_capacity(declared as usize);
        // Exactly the declared size, which is under the cap, then a probe for one byte more: a
        // header that lies stops the inflater there instead of at the stream's end. (The zip
        // crate's reader also fails past the declared size, and checks the CRC-32 at the end.)
        (&mut file).take(declared).read_to_end(&mut out).map_err(|e| bad(format!("unreadable: {e}")))?;
        if (out.len() as u64) < declared {
            return Err(bad(format!("declares {declared} bytes but holds only {}", out.len())));
        }
        match file.read(&mut [0u8; 1]) {
            Ok(0) => {}
            Ok(_) => return Err(bad(format!("inflates past the {declared} bytes its header declares (a zip bomb); refused there"))),
            Err(e) => {
                return Err(bad(format!(
                    "does not end at the {declared} bytes its header declares ({e}): a zip bomb or a damaged archive; refused there"
                )));
            }
        }
        self.read_so_far += declared;
        Ok(Some(out))
    }

    /// Like [`Archive::read`], but a missing entry is an error naming it.
    pub fn require(&mut self, name: &str, why: &str) -> Result<Vec<u8>, Sb3Error> {
        self.read(name)?
            .ok_or_else(|| Sb3Error::Missing(format!("{} has no `{name}` ({why}); found: {}", self.what, self.names.join(", "))))
    }
}

/// A zip of stored (uncompressed) entries, in the given order, with zip's fixed 1980 timestamp so
/// the same model exports to the same bytes.
pub fn write_stored(entries: &[(String, Vec<u8>)]) -> Result<Vec<u8>, Sb3Error> {
    let mut zip = ZipWriter::new(Cursor::new(Vec::new()));
    let options = SimpleFileOptions::default().compression_method(CompressionMethod::Stored);
    let fail = |e: &dyn std::fmt::Display| Sb3Error::Export(format!("writing the zip: {e}"));
    for (name, bytes) in entries {
        zip.start_file(name.as_str(), options).map_err(|e| fail(&e))?;
        zip.write_all(bytes).map_err(|e| fail(&e))?;
    }
    Ok(zip.finish().map_err(|e| fail(&e))?.into_inner())
}
