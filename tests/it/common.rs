//! Helpers shared by the integration-test modules: a temporary project directory that runs
//! the real `mpcbo` binary.
use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

pub const BIN: &str = env!("CARGO_BIN_EXE_mpcbo");

/// A temporary project directory.
pub struct Proj {
    dir: tempfile::TempDir,
}

impl Proj {
    pub fn new() -> Self {
        Proj {
            dir: tempfile::tempdir().unwrap(),
        }
    }
    pub fn path(&self) -> &Path {
        self.dir.path()
    }
    pub fn write(&self, name: &str, text: &str) -> PathBuf {
        let p = self.path().join(name);
        fs::create_dir_all(p.parent().unwrap()).unwrap();
        fs::write(&p, text).unwrap();
        p
    }
    pub fn cmd(&self, args: &[&str]) -> Command {
        let mut c = Command::new(BIN);
        c.args(args)
            .current_dir(self.path())
            .env_remove("MPCBO_TOY_UNIT_SLEEP_MS");
        c
    }
    pub fn run(&self, args: &[&str]) -> Output {
        self.cmd(args).output().unwrap()
    }
    pub fn ok(&self, args: &[&str]) -> String {
        let o = self.run(args);
        assert!(
            o.status.success(),
            "{args:?} failed: {}\n{}",
            text(&o.stderr),
            text(&o.stdout)
        );
        text(&o.stdout)
    }
}

/// The binary as a command, outside any project directory.
pub fn mpcbo() -> Command {
    let mut c = Command::new(BIN);
    c.env_remove("MPCBO_TOY_UNIT_SLEEP_MS");
    c
}

/// Runs the binary with `args` (outside any project directory).
pub fn mpcbo_run(args: &[&str]) -> Output {
    mpcbo().args(args).output().expect("run mpcbo")
}

/// The authors' weight table, if this checkout sits next to the shared data (it is never in
/// the repository).
pub fn authors_table() -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    ["../shared/data", "../../shared/data"]
        .iter()
        .map(|d| root.join(d).join("authors_weight_table_81_TE.csv"))
        .find(|p| p.exists())
}

pub fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).to_string()
}

/// Every non-hidden file of a store except run records: relative path -> bytes.
pub fn snapshot(store: &Path, ext: Option<&str>) -> BTreeMap<String, Vec<u8>> {
    fn walk(root: &Path, d: &Path, ext: Option<&str>, out: &mut BTreeMap<String, Vec<u8>>) {
        let Ok(rd) = fs::read_dir(d) else { return };
        for e in rd.filter_map(Result::ok) {
            let name = e.file_name().to_string_lossy().to_string();
            let p = e.path();
            if name.starts_with('.') || (d == root && name == "runs") {
                continue;
            }
            if p.is_dir() {
                walk(root, &p, ext, out);
            } else if ext.is_none_or(|x| name.ends_with(x)) {
                out.insert(
                    p.strip_prefix(root).unwrap().display().to_string(),
                    fs::read(&p).unwrap(),
                );
            }
        }
    }
    let mut out = BTreeMap::new();
    walk(store, store, ext, &mut out);
    out
}

/// Every Parquet file of the store's entries (units included, run records excluded).
pub fn parquet(store: &Path) -> BTreeMap<String, Vec<u8>> {
    snapshot(store, Some(".parquet"))
}
