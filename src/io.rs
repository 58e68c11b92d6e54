//! File input and output shared by the CLI and the editor: JSON reading with errors that name
//! the file, the line and the field, and atomic writes (temporary file + rename) that never
//! leave a half-written file or replace one unasked.

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use serde::Serialize;
use serde::de::DeserializeOwned;

/// Why a file could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum FileError {
    /// The file could not be read.
    #[error("{path}: cannot read: {source}")]
    Read {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file is not valid JSON of the expected shape.
    #[error("{path}: {message}")]
    Parse {
        /// The file.
        path: PathBuf,
        /// Where and what, from the parser (line, column, field).
        message: String,
    },
    /// The file could not be written.
    #[error("{path}: cannot write: {source}")]
    Write {
        /// The file.
        path: PathBuf,
        /// The cause.
        source: std::io::Error,
    },
    /// The file exists and overwriting was not asked for.
    #[error("{path}: already exists (pass --overwrite to replace it)")]
    Exists {
        /// The file.
        path: PathBuf,
    },
}

/// Where a shipped file (`assets/…`, `scenes/…`, `weights/…`) is: under the working directory
/// if it is there, else beside the executable or up to four folders above it (an installed
/// tree: `bin/aerodm` next to `assets/`), else in the source tree the binary was built from.
pub fn shipped(rel: &str) -> PathBuf {
    let local = Path::new(rel);
    if local.exists() {
        return local.to_path_buf();
    }
    if let Ok(exe) = std::env::current_exe()
        && let Some(p) = exe.ancestors().skip(1).take(5).map(|d| d.join(rel)).find(|p| p.exists())
    {
        return p;
    }
    Path::new(env!("CARGO_MANIFEST_DIR")).join(rel)
}

/// The largest JSON file aerodm reads (256 MiB: a routine or scene is kilobytes, the biggest
/// trajectory of an hour's flight a few megabytes).
pub const MAX_JSON_BYTES: u64 = 256 << 20;

/// Reads a JSON file into `T`, with parse errors that give line, column and what was expected.
/// Only a regular file of at most [`MAX_JSON_BYTES`] is read: a scene path that names a device
/// (`/dev/zero`) or a pipe would never end.
pub fn read_json<T: DeserializeOwned>(path: &Path) -> Result<T, FileError> {
    let text = read_text(path, MAX_JSON_BYTES)?;
    parse_json(path, &text)
}

/// The text of a regular file of at most `limit` bytes.
pub fn read_text(path: &Path, limit: u64) -> Result<String, FileError> {
    let bytes = read_bounded(path, limit, "a JSON file")?;
    String::from_utf8(bytes).map_err(|e| FileError::Read {
        path: path.to_path_buf(),
        source: std::io::Error::new(std::io::ErrorKind::InvalidData, format!("not UTF-8 text: {e}")),
    })
}

/// The bytes of a regular file of at most `limit` bytes (`what` it is, for the message): a
/// folder, a device or a pipe is refused — a device such as /dev/zero never ends.
pub fn read_bounded(path: &Path, limit: u64, what: &str) -> Result<Vec<u8>, FileError> {
    use std::io::{Error, ErrorKind, Read};
    let fail = |source| FileError::Read { path: path.to_path_buf(), source };
    let meta = fs::metadata(path).map_err(fail)?;
    if meta.is_dir() {
        return Err(fail(Error::new(ErrorKind::IsADirectory, "a folder, not a file")));
    }
    if !meta.is_file() {
        return Err(fail(Error::new(ErrorKind::InvalidInput, "not a regular file (a device or a pipe)")));
    }
    let too_big = |n: u64| {
        Error::new(ErrorKind::FileTooLarge, format!("{n} bytes; the most aerodm reads of {what} is {limit} bytes"))
    };
    if meta.len() > limit {
        return Err(fail(too_big(meta.len())));
    }
    let mut bytes = Vec::new();
    fs::File::open(path).and_then(|f| f.take(limit + 1).read_to_end(&mut bytes)).map_err(fail)?;
    if bytes.len() as u64 > limit {
        return Err(fail(too_big(bytes.len() as u64)));
    }
    Ok(bytes)
}

/// Parses JSON text that came from `path` (for the error message). A struct is read from a JSON
/// object only: serde would also fill one from an array, field by field in order, so that
/// `[1, 2, 3]` became settings with their first three fields set.
pub fn parse_json<T: DeserializeOwned>(path: &Path, text: &str) -> Result<T, FileError> {
    if text.trim_start().starts_with('[') && is_struct::<T>() {
        return Err(FileError::Parse {
            path: path.to_path_buf(),
            message: "unexpected content: expected a JSON object `{ … }` of the file's fields, found an array".into(),
        });
    }
    let fail = |field: String, e: serde_json::Error| {
        let what = match e.classify() {
            serde_json::error::Category::Eof => "truncated JSON",
            serde_json::error::Category::Syntax => "malformed JSON",
            serde_json::error::Category::Data => "unexpected content",
            serde_json::error::Category::Io => "read error",
        };
        // The path is `.` at the top level (the whole file, or before any field).
        let at = if field.is_empty() || field == "." { String::new() } else { format!(" in `{field}`") };
        FileError::Parse { path: path.to_path_buf(), message: format!("{what}{at}: {e}") }
    };
    let mut de = serde_json::Deserializer::from_str(text);
    let value = serde_path_to_error::deserialize(&mut de).map_err(|e| fail(e.path().to_string(), e.into_inner()))?;
    de.end().map_err(|e| fail(String::new(), e))?;
    Ok(value)
}

/// Whether `T` deserializes as a struct (asks its deserializer for a struct first): found by
/// letting it ask a deserializer that only records the request.
fn is_struct<T: DeserializeOwned>() -> bool {
    use serde::de::{Deserializer, Error as _, Visitor};
    #[derive(Debug)]
    struct Probe(bool);
    #[derive(Debug)]
    struct Stop;
    impl std::fmt::Display for Stop {
        fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("probe")
        }
    }
    impl std::error::Error for Stop {}
    impl serde::de::Error for Stop {
        fn custom<M: std::fmt::Display>(_: M) -> Self {
            Stop
        }
    }
    impl<'de> Deserializer<'de> for &mut Probe {
        type Error = Stop;
        fn deserialize_any<V: Visitor<'de>>(self, _: V) -> Result<V::Value, Stop> {
            Err(Stop::custom(""))
        }
        fn deserialize_struct<V: Visitor<'de>>(
            self,
            _: &'static str,
            _: &'static [&'static str],
            _: V,
        ) -> Result<V::Value, Stop> {
            self.0 = true;
            Err(Stop)
        }
        serde::forward_to_deserialize_any! {
            bool i8 i16 i32 i64 i128 u8 u16 u32 u64 u128 f32 f64 char str string bytes byte_buf option unit
            unit_struct newtype_struct seq tuple tuple_struct map enum identifier ignored_any
        }
    }
    let mut probe = Probe(false);
    let _ = T::deserialize(&mut probe);
    probe.0
}

#[cfg(test)]
thread_local! {
    /// Tests only: the bytes [`write_atomic`] finds room for on this thread (`None`: as the
    /// disk has), so that a full disk (ENOSPC part-way through a write) can be met on purpose.
    pub(crate) static DISK_ROOM: std::cell::Cell<Option<usize>> = const { std::cell::Cell::new(None) };
}

/// Writes `bytes` to `path` atomically: a temporary file in the same folder, flushed, then
/// persisted over the target. Refuses to replace an existing file unless `overwrite` — also one
/// that appears while the file is written (the final step is a no-clobber rename).
pub fn write_atomic(path: &Path, bytes: &[u8], overwrite: bool) -> Result<(), FileError> {
    let exists = || FileError::Exists { path: path.to_path_buf() };
    if !overwrite && path.exists() {
        return Err(exists());
    }
    let werr = |source| FileError::Write { path: path.to_path_buf(), source };
    let dir = path.parent().filter(|p| !p.as_os_str().is_empty()).unwrap_or(Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_else(|| "out".into());
    // The temporary file carries the writer's process id: one left by a writer that was
    // killed mid-write (it cannot clean up after a SIGKILL) is removed by the next write.
    let prefix = format!(".{name}.");
    remove_stale_temporaries(dir, &prefix);
    let mut tmp = tempfile::Builder::new()
        .prefix(&format!("{prefix}{}.", std::process::id()))
        .suffix(".tmp")
        .tempfile_in(dir)
        .map_err(werr)?;
    #[cfg(test)]
    if let Some(room) = DISK_ROOM.get().filter(|&r| r < bytes.len()) {
        // A disk with `room` bytes left: what fits is written, then the device is full (ENOSPC).
        tmp.write_all(&bytes[..room]).map_err(werr)?;
        return Err(werr(std::io::Error::from_raw_os_error(28)));
    }
    tmp.write_all(bytes).and_then(|_| tmp.as_file().sync_all()).map_err(werr)?;
    // A temporary file is private (0600); the file written is not: it keeps the permissions of
    // the one it replaces, or gets a new file's usual 0644 (another user's uploader must read a
    // show file).
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt;
        let mode = fs::metadata(path).map_or(0o644, |m| m.permissions().mode() & 0o7777);
        tmp.as_file().set_permissions(fs::Permissions::from_mode(mode)).map_err(werr)?;
    }
    let persisted = if overwrite { tmp.persist(path) } else { tmp.persist_noclobber(path) };
    match persisted {
        Ok(_) => Ok(()),
        Err(e) if !overwrite && e.error.kind() == std::io::ErrorKind::AlreadyExists => Err(exists()),
        Err(e) => Err(werr(e.error)),
    }
}

/// Moves an unreadable file of aerodm's own (a cache, the recovery copy, the recent list) out
/// of the way, to `NAME.corrupt` beside it (replacing an older one), so that it is made afresh
/// and can still be looked at; returns the note to show the user. `why` says what was wrong.
pub fn set_aside(path: &Path, why: &str) -> String {
    let mut aside = path.as_os_str().to_owned();
    aside.push(".corrupt");
    let aside = PathBuf::from(aside);
    match fs::rename(path, &aside) {
        Ok(()) => {
            format!("{} was unreadable ({why}); set aside as {} and made afresh", path.display(), aside.display())
        }
        Err(e) => format!("{} was unreadable ({why}) and could not be set aside ({e}); it is ignored", path.display()),
    }
}

/// Removes the temporary files `PREFIX<pid>.<random>.tmp` in `dir` whose writer process is no
/// longer running (killed mid-write).
fn remove_stale_temporaries(dir: &Path, prefix: &str) {
    let Ok(entries) = fs::read_dir(dir) else { return };
    for e in entries.flatten() {
        let name = e.file_name().to_string_lossy().into_owned();
        let Some(pid) = name
            .strip_prefix(prefix)
            .filter(|rest| rest.ends_with(".tmp"))
            .and_then(|rest| rest.split('.').next())
            .and_then(|p| p.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !process_alive(pid) {
            let _ = fs::remove_file(e.path());
        }
    }
}

/// Whether a process with this id runs (on systems without `/proc`, assumed so).
fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    !proc.is_dir() || proc.join(pid.to_string()).exists()
}

/// The folder where aerodm keeps its own files of `kind` ([`dirs::config_dir`] or
/// [`dirs::cache_dir`] — on Linux `$XDG_CONFIG_HOME` or `~/.config`, `$XDG_CACHE_HOME` or
/// `~/.cache` — and `aerodm` in it); `None` where the system has no such folder.
pub fn user_dir(kind: UserDir) -> Option<PathBuf> {
    match kind {
        UserDir::Config => dirs::config_dir(),
        UserDir::Cache => dirs::cache_dir(),
    }
    .map(|d| d.join("aerodm"))
}

/// Which of the user's folders ([`user_dir`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum UserDir {
    /// Settings and state: recent files, the recovery file.
    Config,
    /// What can be made again: the venues' distance fields.
    Cache,
}

/// `target` as a path relative to the folder `dir` (both absolute, or both relative to the same
/// folder); `target` unchanged when one is absolute and the other is not.
pub fn relative_path(target: &Path, dir: &Path) -> String {
    if target.is_absolute() != dir.is_absolute() {
        return target.display().to_string();
    }
    let t: Vec<_> = target.components().collect();
    let d: Vec<_> = dir.components().collect();
    let common = t.iter().zip(&d).take_while(|(a, b)| a == b).count();
    let mut out = PathBuf::new();
    for _ in common..d.len() {
        out.push("..");
    }
    for c in &t[common..] {
        out.push(c);
    }
    out.display().to_string()
}

/// Refuses two outputs of one command that name the same file (the second write would silently
/// replace the first): `outputs` are `(flag, path)` pairs, compared as absolute paths with `.` and
/// `..` resolved and symbolic links of their folders followed.
pub fn distinct_outputs(outputs: &[(&str, Option<&Path>)]) -> Result<(), String> {
    fn key(p: &Path) -> PathBuf {
        let abs = std::path::absolute(p).unwrap_or_else(|_| p.to_path_buf());
        let mut out = PathBuf::new();
        for c in abs.components() {
            match c {
                std::path::Component::ParentDir => {
                    out.pop();
                }
                std::path::Component::CurDir => {}
                c => out.push(c),
            }
        }
        match (out.parent().and_then(|d| fs::canonicalize(d).ok()), out.file_name()) {
            (Some(dir), Some(name)) => dir.join(name),
            _ => out,
        }
    }
    let given: Vec<(&str, &Path, PathBuf)> =
        outputs.iter().filter_map(|&(flag, p)| p.map(|p| (flag, p, key(p)))).collect();
    for (i, (a, pa, ka)) in given.iter().enumerate() {
        if let Some((b, _, _)) = given[..i].iter().find(|(_, _, kb)| kb == ka) {
            return Err(format!(
                "{b} and {a} both name {}: each output needs its own file (the second would replace the first)",
                pa.display()
            ));
        }
    }
    Ok(())
}

/// Serializes `value` as pretty JSON and writes it atomically.
pub fn write_json<T: Serialize>(path: &Path, value: &T, overwrite: bool) -> Result<(), FileError> {
    let text = serde_json::to_string_pretty(value)
        .map_err(|e| FileError::Write { path: path.to_path_buf(), source: std::io::Error::other(e) })?;
    write_atomic(path, text.as_bytes(), overwrite)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_device_a_folder_or_an_oversized_file_is_refused_before_it_is_read() {
        // /dev/zero never ends: read whole, it would fill the memory.
        let e = read_json::<serde_json::Value>(Path::new("/dev/zero")).unwrap_err().to_string();
        assert!(e.contains("/dev/zero") && e.contains("not a regular file"), "{e}");
        let dir = tempfile::tempdir().unwrap();
        let e = read_json::<serde_json::Value>(dir.path()).unwrap_err().to_string();
        assert!(e.contains("a folder"), "{e}");
        let big = dir.path().join("big.json");
        fs::write(&big, format!("[{}0]", "0,".repeat(600))).unwrap();
        let e = read_text(&big, 1000).unwrap_err().to_string();
        assert!(e.contains("1203 bytes") && e.contains("1000"), "{e}");
        assert_eq!(read_text(&big, 2000).unwrap().len(), 1203);
    }

    #[test]
    fn atomic_write_refuses_to_overwrite_unless_asked() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("a.json");
        write_atomic(&p, b"one", false).unwrap();
        assert!(matches!(write_atomic(&p, b"two", false), Err(FileError::Exists { .. })));
        assert_eq!(fs::read(&p).unwrap(), b"one");
        write_atomic(&p, b"two", true).unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        // No temporary file left behind.
        assert_eq!(fs::read_dir(dir.path()).unwrap().count(), 1);
        // Readable by others as a new file is, and a replaced one keeps its permissions.
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            assert_eq!(fs::metadata(&p).unwrap().permissions().mode() & 0o777, 0o644);
            fs::set_permissions(&p, fs::Permissions::from_mode(0o640)).unwrap();
            write_atomic(&p, b"three", true).unwrap();
            assert_eq!(fs::metadata(&p).unwrap().permissions().mode() & 0o777, 0o640);
        }
    }

    #[test]
    fn two_outputs_naming_one_file_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let a = dir.path().join("a.json");
        let same = dir.path().join("sub/../a.json");
        fs::create_dir(dir.path().join("sub")).unwrap();
        let e = distinct_outputs(&[("--output", Some(&a)), ("--frames", None), ("--report", Some(&same))]).unwrap_err();
        assert!(e.contains("--output and --report") && e.contains("a.json"), "{e}");
        let b = dir.path().join("b.json");
        distinct_outputs(&[("--output", Some(&a)), ("--report", Some(&b))]).unwrap();
        #[cfg(unix)]
        {
            std::os::unix::fs::symlink(dir.path(), dir.path().join("link")).unwrap();
            let linked = dir.path().join("link/a.json");
            assert!(distinct_outputs(&[("-o", Some(&a)), ("--report", Some(&linked))]).is_err());
        }
    }

    #[test]
    fn a_struct_is_not_filled_from_an_array() {
        #[derive(Debug, serde::Deserialize)]
        #[serde(default)]
        #[allow(dead_code)]
        struct S {
            a: f64,
            b: f64,
        }
        impl Default for S {
            fn default() -> Self {
                S { a: 1.0, b: 2.0 }
            }
        }
        // serde alone fills it field by field.
        assert!(serde_json::from_str::<S>("[5, 6]").is_ok());
        let e = parse_json::<S>(Path::new("s.json"), " [5, 6]").unwrap_err().to_string();
        assert!(e.contains("s.json") && e.contains("expected a JSON object"), "{e}");
        assert!(parse_json::<S>(Path::new("s.json"), "{\"a\": 3}").is_ok());
        // Arrays are still read where the file is one.
        assert_eq!(parse_json::<Vec<[f32; 2]>>(Path::new("h.json"), "[[1, 2]]").unwrap(), vec![[1.0, 2.0]]);
        assert!(parse_json::<Option<S>>(Path::new("o.json"), "null").unwrap().is_none());
    }

    #[test]
    fn a_file_set_aside_is_kept_beside_under_a_new_name() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("recent.json");
        fs::write(&p, "{garbage").unwrap();
        let note = set_aside(&p, "malformed JSON");
        assert!(!p.exists() && note.contains("recent.json.corrupt") && note.contains("malformed"), "{note}");
        assert_eq!(fs::read(dir.path().join("recent.json.corrupt")).unwrap(), b"{garbage");
    }

    #[test]
    fn parse_errors_name_the_file_and_position() {
        let e = parse_json::<serde_json::Value>(Path::new("x.json"), "{\"a\": [1, 2").unwrap_err().to_string();
        assert!(e.contains("x.json") && e.contains("truncated") && e.contains("line 1"), "{e}");
    }
}
