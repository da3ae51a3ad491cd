//! Atomic output for every file and folder spikedrive writes (models, checkpoints, metrics, reports,
//! recordings): the data goes to a hidden sibling, is synced, renamed over the target, and the parent
//! folder is synced so that the rename itself survives a power loss. A reader sees the old content or
//! the new one, never a mix; a failed write leaves the old content and no temporary behind.

use std::fs::{self, File};
use std::io::{self, Write};
use std::path::{Path, PathBuf};

/// An I/O failure with the path it concerns.
#[derive(Debug, thiserror::Error)]
#[error("{action} {}: {source}", path.display())]
pub struct AtomicError {
    /// What was being done (`creating`, `writing`, `syncing`, `renaming to`, ...).
    pub action: &'static str,
    /// The file or folder concerned.
    pub path: PathBuf,
    /// The operating system's error.
    #[source]
    pub source: io::Error,
}

fn fail<'a>(action: &'static str, path: &'a Path) -> impl FnOnce(io::Error) -> AtomicError + 'a {
    move |source| AtomicError {
        action,
        path: path.to_owned(),
        source,
    }
}

/// The folder holding `path` (`.` for a bare file name).
fn parent_of(path: &Path) -> &Path {
    match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p,
        _ => Path::new("."),
    }
}

/// A hidden sibling of `path` unique to this process, thread and moment: `.NAME.KIND-PID-NANOS`.
pub fn sibling(path: &Path, kind: &str) -> Result<PathBuf, AtomicError> {
    let name = path.file_name().ok_or_else(|| AtomicError {
        action: "naming a sibling of",
        path: path.to_owned(),
        source: io::Error::new(io::ErrorKind::InvalidInput, "the path has no file name"),
    })?;
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos());
    Ok(parent_of(path).join(format!(
        ".{}.{kind}-{}-{nanos}",
        name.to_string_lossy(),
        std::process::id()
    )))
}

/// Makes a folder's entries (new files, renames) durable.
pub fn sync_dir(dir: &Path) -> Result<(), AtomicError> {
    File::open(dir)
        .and_then(|f| f.sync_all())
        .map_err(fail("syncing folder", dir))
}

/// A file being written under a temporary name; [`AtomicFile::commit`] puts it in place. Dropped
/// without a commit, it removes its temporary and the target stays as it was.
#[derive(Debug)]
pub struct AtomicFile {
    file: Option<io::BufWriter<File>>,
    tmp: PathBuf,
    path: PathBuf,
}

impl AtomicFile {
    /// Starts writing what will become `path`.
    pub fn create(path: &Path) -> Result<AtomicFile, AtomicError> {
        let tmp = sibling(path, "tmp")?;
        let file = File::create(&tmp).map_err(fail("creating", &tmp))?;
        Ok(AtomicFile {
            file: Some(io::BufWriter::new(file)),
            tmp,
            path: path.to_owned(),
        })
    }

    /// The final path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Flushes and syncs the data, renames it onto the final path and syncs the folder.
    pub fn commit(mut self) -> Result<(), AtomicError> {
        let writer = self.file.take().expect("only commit takes the file");
        let file = writer
            .into_inner()
            .map_err(|e| fail("writing", &self.tmp)(e.into_error()))?;
        file.sync_all().map_err(fail("syncing", &self.tmp))?;
        drop(file);
        fs::rename(&self.tmp, &self.path).map_err(fail("renaming into place", &self.path))?;
        sync_dir(parent_of(&self.path))
    }
}

impl Write for AtomicFile {
    fn write(&mut self, buf: &[u8]) -> io::Result<usize> {
        self.file.as_mut().expect("open until commit").write(buf)
    }

    fn flush(&mut self) -> io::Result<()> {
        self.file.as_mut().expect("open until commit").flush()
    }
}

impl Drop for AtomicFile {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            // Not committed: the target keeps its old content; the temporary must not stay behind.
            let _ = fs::remove_file(&self.tmp);
        }
    }
}

/// Writes `bytes` to `path` atomically.
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), AtomicError> {
    let mut file = AtomicFile::create(path)?;
    let tmp = file.tmp.clone();
    file.write_all(bytes).map_err(fail("writing", &tmp))?;
    file.commit()
}

/// Where [`replace_dir`] moves the folder it replaces while it puts the new one in place:
/// `.NAME.old` beside `dst`. After a crash between its two renames this is the only copy, so readers
/// that must recover (a training run's checkpoint) look here when `dst` is missing.
pub fn displaced(dst: &Path) -> Result<PathBuf, AtomicError> {
    let name = dst.file_name().ok_or_else(|| AtomicError {
        action: "naming the displaced copy of",
        path: dst.to_owned(),
        source: io::Error::new(io::ErrorKind::InvalidInput, "the path has no file name"),
    })?;
    Ok(parent_of(dst).join(format!(".{}.old", name.to_string_lossy())))
}

/// Replaces folder `dst` by the complete folder `staged` (a sibling of `dst`, its files already synced):
/// `dst` is moved to [`displaced`], `staged` renamed into place, the parent synced, then the displaced
/// folder removed. If the second rename fails the old folder is put back, so `dst` is never lost.
pub fn replace_dir(staged: &Path, dst: &Path) -> Result<(), AtomicError> {
    let old = displaced(dst)?;
    if dst.exists() {
        if old.exists() {
            // A leftover of an earlier crash after its second rename: `dst` is the newer copy.
            fs::remove_dir_all(&old).map_err(fail("removing", &old))?;
        }
        fs::rename(dst, &old).map_err(fail("moving aside", dst))?;
    }
    if let Err(source) = fs::rename(staged, dst) {
        if old.exists() && !dst.exists() {
            let _ = fs::rename(&old, dst);
        }
        return Err(fail("renaming into place", dst)(source));
    }
    sync_dir(parent_of(dst))?;
    if old.exists() {
        fs::remove_dir_all(&old).map_err(fail("removing", &old))?;
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn scratch(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("spikedrive-files-{name}-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        fs::create_dir_all(&dir).unwrap();
        dir
    }

    fn entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn write_file_replaces_the_content_and_leaves_no_temporary() {
        let dir = scratch("write");
        let path = dir.join("a.bin");
        write_file(&path, b"one").unwrap();
        write_file(&path, b"two").unwrap();
        assert_eq!(fs::read(&path).unwrap(), b"two");
        assert_eq!(entries(&dir), ["a.bin"]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn an_uncommitted_file_keeps_the_old_content() {
        let dir = scratch("drop");
        let path = dir.join("a.bin");
        write_file(&path, b"old").unwrap();
        let mut file = AtomicFile::create(&path).unwrap();
        file.write_all(b"half-written").unwrap();
        drop(file);
        assert_eq!(fs::read(&path).unwrap(), b"old");
        assert_eq!(entries(&dir), ["a.bin"]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_write_into_a_missing_folder_names_the_path() {
        let dir = scratch("missing");
        let path = dir.join("no-such-folder").join("a.bin");
        let err = write_file(&path, b"x").unwrap_err();
        assert_eq!(err.action, "creating");
        assert!(err.to_string().contains("no-such-folder"), "{err}");
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn replace_dir_swaps_folders_and_removes_the_old_one() {
        let dir = scratch("dir");
        let dst = dir.join("model");
        fs::create_dir(&dst).unwrap();
        fs::write(dst.join("f"), b"old").unwrap();
        let staged = sibling(&dst, "staging").unwrap();
        fs::create_dir(&staged).unwrap();
        fs::write(staged.join("f"), b"new").unwrap();
        replace_dir(&staged, &dst).unwrap();
        assert_eq!(fs::read(dst.join("f")).unwrap(), b"new");
        assert_eq!(entries(&dir), ["model"]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn replace_dir_after_a_crash_between_its_renames_installs_the_new_folder() {
        let dir = scratch("dir-crash");
        let dst = dir.join("checkpoint");
        let old = displaced(&dst).unwrap();
        fs::create_dir(&old).unwrap();
        fs::write(old.join("f"), b"survivor").unwrap();
        let staged = dir.join("staged");
        fs::create_dir(&staged).unwrap();
        fs::write(staged.join("f"), b"new").unwrap();
        replace_dir(&staged, &dst).unwrap();
        assert_eq!(fs::read(dst.join("f")).unwrap(), b"new");
        assert_eq!(entries(&dir), ["checkpoint"]);
        fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn replace_dir_keeps_the_old_folder_when_the_staged_one_is_missing() {
        let dir = scratch("dir-fail");
        let dst = dir.join("model");
        fs::create_dir(&dst).unwrap();
        fs::write(dst.join("f"), b"old").unwrap();
        assert!(replace_dir(&dir.join("absent"), &dst).is_err());
        assert_eq!(fs::read(dst.join("f")).unwrap(), b"old");
        assert_eq!(entries(&dir), ["model"]);
        fs::remove_dir_all(&dir).unwrap();
    }
}
