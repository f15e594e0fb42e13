//! File-system helpers shared by every writer: atomic replacement of an output file (a
//! failure, a crash or Ctrl-C never leaves a half-written file where the user expects a
//! result, and no temporary file outlives its process unnoticed), refusing an output that
//! would destroy an input, and advisory locks.
pub mod interrupt;

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// A write that failed, with the file it was meant for.
#[derive(Debug, thiserror::Error)]
// The cause is part of the message (not a `#[source]`), so it is printed once however the
// error is displayed.
#[error("cannot write {}: {source}", path.display())]
pub struct WriteError {
    pub path: PathBuf,
    pub source: io::Error,
}

/// Temporary files of this process that a Ctrl-C or SIGTERM must remove (see
/// [`interrupt`]); [`AtomicFile`] registers its own.
static TEMPS: Mutex<Vec<PathBuf>> = Mutex::new(Vec::new());

/// Adds `path` to the files removed when the process is interrupted.
pub fn register_temp(path: &Path) {
    let mut t = TEMPS.lock().unwrap_or_else(|e| e.into_inner());
    t.push(path.to_path_buf());
}

/// Takes `path` off that list (it was renamed into place or removed).
pub fn unregister_temp(path: &Path) {
    let mut t = TEMPS.lock().unwrap_or_else(|e| e.into_inner());
    t.retain(|p| p != path);
}

/// Removes every registered temporary file (on an interrupt).
pub fn remove_registered_temps() {
    let t = TEMPS.lock().unwrap_or_else(|e| e.into_inner());
    for p in t.iter() {
        let _ = std::fs::remove_file(p);
    }
}

/// The folder `path` lives in (`.` for a bare file name).
pub fn parent_dir(path: &Path) -> PathBuf {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    }
}

/// A sibling of `path` named `.NAME.SUFFIX` (hidden, in the same folder, so a rename onto
/// `path` stays on one file system).
pub fn sibling(path: &Path, suffix: &str) -> io::Result<PathBuf> {
    let name = path
        .file_name()
        .ok_or_else(|| io::Error::new(io::ErrorKind::InvalidInput, "not a file path"))?;
    let mut s = std::ffi::OsString::from(".");
    s.push(name);
    s.push(".");
    s.push(suffix);
    Ok(parent_dir(path).join(s))
}

/// A file written under a temporary name next to its destination and renamed over it by
/// [`AtomicFile::commit`]. Dropped without a commit (an error, a panic), it removes itself;
/// on Ctrl-C or SIGTERM [`interrupt`] removes it. Stale temporaries of processes that were
/// killed outright (`kill -9`) are removed by the next writer of the same file.
pub struct AtomicFile {
    path: PathBuf,
    tmp: PathBuf,
    file: Option<File>,
}

impl AtomicFile {
    /// Creates the temporary file for `path`.
    pub fn create(path: &Path) -> Result<AtomicFile, WriteError> {
        let err = |source| WriteError {
            path: path.to_path_buf(),
            source,
        };
        let tmp = sibling(path, &format!("{}.tmp", std::process::id())).map_err(err)?;
        remove_stale_temps(path);
        register_temp(&tmp);
        match File::create(&tmp) {
            Ok(file) => Ok(AtomicFile {
                path: path.to_path_buf(),
                tmp,
                file: Some(file),
            }),
            Err(e) => {
                unregister_temp(&tmp);
                Err(err(e))
            }
        }
    }

    /// The destination.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The open temporary file.
    pub fn file(&mut self) -> &mut File {
        self.file
            .as_mut()
            .expect("an AtomicFile holds its file until commit")
    }

    /// Syncs the file and renames it over the destination.
    pub fn commit(mut self) -> Result<(), WriteError> {
        let err = |source| WriteError {
            path: self.path.clone(),
            source,
        };
        let file = self.file.take().expect("committed once");
        file.sync_all().map_err(err)?;
        drop(file);
        std::fs::rename(&self.tmp, &self.path).map_err(err)?;
        unregister_temp(&self.tmp);
        Ok(())
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            let _ = std::fs::remove_file(&self.tmp);
            unregister_temp(&self.tmp);
        }
    }
}

/// Removes `.NAME.PID.tmp` siblings of `path` whose process no longer runs (left by a
/// `kill -9` or a power cut). Only on Unix, where a PID can be checked.
fn remove_stale_temps(path: &Path) {
    let (Some(name), Ok(dir)) = (path.file_name(), std::fs::read_dir(parent_dir(path))) else {
        return;
    };
    let prefix = format!(".{}.", name.to_string_lossy());
    for entry in dir.flatten() {
        let file_name = entry.file_name().to_string_lossy().into_owned();
        let Some(pid) = file_name
            .strip_prefix(&prefix)
            .and_then(|rest| rest.strip_suffix(".tmp"))
            .and_then(|pid| pid.parse::<u32>().ok())
        else {
            continue;
        };
        if pid != std::process::id() && !process_alive(pid) {
            let _ = std::fs::remove_file(entry.path());
        }
    }
}

/// Whether process `pid` exists (on other systems than Unix: assumed so).
pub fn process_alive(pid: u32) -> bool {
    #[cfg(unix)]
    {
        let Ok(pid) = libc::pid_t::try_from(pid) else {
            return false;
        };
        // SAFETY: kill with signal 0 only checks that the process exists.
        let r = unsafe { libc::kill(pid, 0) };
        r == 0 || io::Error::last_os_error().raw_os_error() == Some(libc::EPERM)
    }
    #[cfg(not(unix))]
    {
        let _ = pid;
        true
    }
}

/// Writes `path` through `fill`: into a temporary file in the same folder, flushed and synced,
/// then renamed over `path`. On any error the temporary file is removed and `path` is left
/// as it was.
pub fn atomic_write<F>(path: &Path, fill: F) -> Result<(), WriteError>
where
    F: FnOnce(&mut BufWriter<File>) -> io::Result<()>,
{
    let mut out = AtomicFile::create(path)?;
    let filled = (|| {
        let file = out.file().try_clone()?;
        let mut w = BufWriter::new(file);
        fill(&mut w)?;
        w.flush()
    })();
    filled.map_err(|source| WriteError {
        path: path.to_path_buf(),
        source,
    })?;
    out.commit()
}

/// An output that would overwrite one of the inputs.
#[derive(Debug, thiserror::Error)]
#[error("refusing to write {}: it is {what} {}", output.display(), input.display())]
pub struct ClobberError {
    pub output: PathBuf,
    pub input: PathBuf,
    pub what: &'static str,
}

/// Whether two paths name the same existing file (after resolving links).
pub fn same_file(a: &Path, b: &Path) -> bool {
    match (std::fs::canonicalize(a), std::fs::canonicalize(b)) {
        (Ok(x), Ok(y)) => x == y,
        _ => false,
    }
}

/// Fails if `output` is a folder, or names the same file as any of `inputs` (each with
/// what it is, e.g. "the input" or "the labels file"), so that `-o` can never replace a
/// user's data with a result.
pub fn check_output(output: &Path, inputs: &[(&'static str, &Path)]) -> Result<(), ClobberError> {
    if output.is_dir() {
        return Err(ClobberError {
            output: output.to_path_buf(),
            input: output.to_path_buf(),
            what: "a folder:",
        });
    }
    for &(what, input) in inputs {
        if same_file(output, input) {
            return Err(ClobberError {
                output: output.to_path_buf(),
                input: input.to_path_buf(),
                what,
            });
        }
    }
    Ok(())
}

/// Takes an exclusive advisory lock on `file` without waiting: `Ok(false)` when another
/// process holds it. Released when the file is closed, also by a killed process. Locks
/// are taken on Unix only (elsewhere this always succeeds).
pub fn try_lock(file: &File) -> io::Result<bool> {
    #[cfg(unix)]
    {
        use std::os::unix::io::AsRawFd;
        // SAFETY: flock on a file descriptor this `File` owns.
        let r = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
        if r == 0 {
            return Ok(true);
        }
        let e = io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
            Ok(false)
        } else {
            Err(e)
        }
    }
    #[cfg(not(unix))]
    {
        let _ = file;
        Ok(true)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    fn temp_dir(name: &str) -> PathBuf {
        let dir = std::env::temp_dir().join(format!("fmgpu-fsutil-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir
    }

    #[test]
    fn failed_fill_leaves_old_file_and_no_temp() {
        let dir = temp_dir("fill");
        let target = dir.join("out.txt");
        std::fs::write(&target, "old").unwrap();
        let r = atomic_write(&target, |w| {
            w.write_all(b"half")?;
            Err(io::Error::other("boom"))
        });
        assert!(r.unwrap_err().to_string().contains("out.txt"));
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "old");
        let leftovers: Vec<_> = std::fs::read_dir(&dir).unwrap().collect();
        assert_eq!(leftovers.len(), 1, "temporary file left behind");
        assert!(TEMPS.lock().unwrap().is_empty(), "still registered");

        atomic_write(&target, |w| w.write_all(b"new")).unwrap();
        assert_eq!(std::fs::read_to_string(&target).unwrap(), "new");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn stale_temporaries_of_dead_processes_are_removed() {
        let dir = temp_dir("stale");
        let target = dir.join("lib.fmlib");
        // PID 0 is never a user process's; a number above the largest PID cannot run.
        let stale = dir.join(".lib.fmlib.4294967290.tmp");
        std::fs::write(&stale, "left by kill -9").unwrap();
        let other = dir.join(".other.fmlib.4294967290.tmp");
        std::fs::write(&other, "another file's").unwrap();
        atomic_write(&target, |w| w.write_all(b"x")).unwrap();
        if cfg!(unix) {
            assert!(!stale.exists(), "the stale temporary is still there");
        }
        assert!(other.exists(), "only this file's temporaries are swept");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn outputs_that_are_inputs_are_refused() {
        let dir = temp_dir("clobber");
        let input = dir.join("take.bvh");
        std::fs::write(&input, "HIERARCHY").unwrap();
        let via_dots = dir.join(".").join("take.bvh");
        let e = check_output(&via_dots, &[("the input", &input)]).unwrap_err();
        assert!(e.to_string().contains("take.bvh"), "{e}");
        assert!(check_output(&dir, &[]).is_err(), "a folder is no output");
        assert!(check_output(&dir.join("new.fmlib"), &[("the input", &input)]).is_ok());
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_second_lock_on_the_same_file_is_refused() {
        let dir = temp_dir("lock");
        let p = dir.join("journal");
        let a = File::create(&p).unwrap();
        let b = std::fs::OpenOptions::new().write(true).open(&p).unwrap();
        assert!(try_lock(&a).unwrap());
        if cfg!(unix) {
            assert!(!try_lock(&b).unwrap(), "flock is per open file description");
        }
        drop(a);
        assert!(try_lock(&b).unwrap(), "released on close");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
