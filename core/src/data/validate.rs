//! Full content check of a [`Dataset`]: checksums, poses, intrinsics, labels, indices.
//! Every problem names the file, the tensor and the (scene, view) index, and says what was
//! expected.

use std::fmt;
use std::path::{Path, PathBuf};

use rayon::prelude::*;
use sha2::{Digest, Sha256};

use super::meta::{Meta, ShardEntry};
use super::shard::Dtype;
use super::shard::{f16_is_finite, Shard};
use crate::{Error, Result};

/// Tolerance on `|R^T R - I|` (max entry); `det R` must then be positive (+1).
pub const ROTATION_TOLERANCE: f64 = 1e-4;
/// Tolerance on the fixed entries of poses (`0 0 0 1`) and intrinsics (`0 0 1`, zero skew).
pub const FIXED_ENTRY_TOLERANCE: f64 = 1e-6;
/// At most this many problems are listed per (shard, tensor); the rest are counted.
pub const MAX_PROBLEMS_PER_TENSOR: usize = 16;

/// One problem found by [`Dataset::validate`].
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    /// The file (a shard, or `meta.json`).
    pub path: PathBuf,
    /// The tensor (`cam_to_world`, ...), or `file` for whole-file problems.
    pub tensor: String,
    /// Scene index within the shard (the tensor's leading index).
    pub scene: Option<usize>,
    /// The same scene's global index in the dataset.
    pub global_scene: Option<usize>,
    pub view: Option<usize>,
    /// What was expected and what was found.
    pub message: String,
}

impl Problem {
    /// A problem of a whole tensor or file (no scene or view).
    fn whole(path: PathBuf, tensor: impl Into<String>, message: String) -> Problem {
        Problem {
            path,
            tensor: tensor.into(),
            scene: None,
            global_scene: None,
            view: None,
            message,
        }
    }

    /// `tensor[scene 3 (dataset scene 123), view 1]`, or just the tensor.
    pub fn what(&self) -> String {
        let mut idx = Vec::new();
        if let Some(s) = self.scene {
            match self.global_scene {
                Some(g) => idx.push(format!("scene {s} (dataset scene {g})")),
                None => idx.push(format!("scene {s}")),
            }
        }
        if let Some(v) = self.view {
            idx.push(format!("view {v}"));
        }
        if idx.is_empty() {
            self.tensor.clone()
        } else {
            format!("{}[{}]", self.tensor, idx.join(", "))
        }
    }

    /// The problem an error of opening a dataset describes (its file and field).
    pub fn from_error(e: Error) -> Problem {
        match e {
            Error::Invalid {
                path,
                what,
                message,
            } => Problem::whole(path, what, message),
            Error::Io { path, source } => Problem::whole(path, "file", source.to_string()),
            other => Problem::whole(PathBuf::new(), "dataset", other.to_string()),
        }
    }

    /// As an [`Error::Invalid`].
    pub fn to_error(&self) -> Error {
        Error::invalid(&self.path, self.what(), &self.message)
    }
}

impl fmt::Display for Problem {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{}: {}: {}",
            self.path.display(),
            self.what(),
            self.message
        )
    }
}

/// The outcome of [`Dataset::validate`]: every problem found (empty when the dataset is good).
#[derive(Debug, Clone, Default)]
pub struct Report {
    pub problems: Vec<Problem>,
    pub shards_checked: usize,
    pub scenes_checked: usize,
    /// Dataset directory (names the dataset in [`Report::into_result`]).
    pub dir: PathBuf,
}

impl Report {
    pub fn is_ok(&self) -> bool {
        self.problems.is_empty()
    }

    /// `Ok(())` when there is no problem, else the first problem's error on one line, with
    /// how many more there are and the command that lists them.
    pub fn into_first_error(self) -> Result<()> {
        let Some(first) = self.problems.first() else {
            return Ok(());
        };
        let more = self.problems.len() - 1;
        if more == 0 {
            return Err(first.to_error());
        }
        let message = format!(
            "{} (and {more} more problems: `snerl dataset check {}` lists them)",
            first.message,
            self.dir.display()
        );
        Err(Error::invalid(&first.path, first.what(), message))
    }

    /// `Ok(())` when there is no problem; the problem's error when there is one; otherwise an
    /// [`Error::Invalid`] on the dataset directory listing them all.
    pub fn into_result(self) -> Result<()> {
        match self.problems.len() {
            0 => Ok(()),
            1 => Err(self.problems[0].to_error()),
            n => {
                let list: Vec<String> = self.problems.iter().map(|p| format!("  {p}")).collect();
                Err(Error::invalid(
                    &self.dir,
                    "dataset",
                    format!("{n} problems:\n{}", list.join("\n")),
                ))
            }
        }
    }
}

impl fmt::Display for Report {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.is_ok() {
            return write!(
                f,
                "{}: ok ({} shards, {} scenes)",
                self.dir.display(),
                self.shards_checked,
                self.scenes_checked
            );
        }
        writeln!(
            f,
            "{}: {} problems ({} shards, {} scenes):",
            self.dir.display(),
            self.problems.len(),
            self.shards_checked,
            self.scenes_checked
        )?;
        for p in &self.problems {
            writeln!(f, "  {p}")?;
        }
        Ok(())
    }
}

/// Problems of one shard, capped per tensor.
struct Collector<'a> {
    path: &'a Path,
    start: usize,
    out: Vec<Problem>,
    counts: Vec<(String, usize)>,
}

impl<'a> Collector<'a> {
    fn push(&mut self, tensor: &str, scene: Option<usize>, view: Option<usize>, message: String) {
        let count = match self.counts.iter_mut().find(|(t, _)| t == tensor) {
            Some((_, c)) => c,
            None => {
                self.counts.push((tensor.to_owned(), 0));
                &mut self.counts.last_mut().unwrap().1
            }
        };
        *count += 1;
        if *count <= MAX_PROBLEMS_PER_TENSOR {
            self.out.push(Problem {
                path: self.path.to_path_buf(),
                tensor: tensor.into(),
                scene,
                global_scene: scene.map(|s| s + self.start),
                view,
                message,
            });
        }
    }

    fn finish(mut self) -> Vec<Problem> {
        for (tensor, count) in std::mem::take(&mut self.counts) {
            if count > MAX_PROBLEMS_PER_TENSOR {
                let message = format!(
                    "... and {} more problems in this tensor",
                    count - MAX_PROBLEMS_PER_TENSOR
                );
                self.out
                    .push(Problem::whole(self.path.to_path_buf(), tensor, message));
            }
        }
        self.out
    }
}

/// sha256 of a mapped file, streamed in chunks, as lower-case hex.
pub fn sha256_hex(bytes: &[u8]) -> String {
    let mut h = Sha256::new();
    for chunk in bytes.chunks(8 << 20) {
        h.update(chunk);
    }
    h.finalize().iter().map(|b| format!("{b:02x}")).collect()
}

/// What the checks read: a dataset's directory, its meta and its mapped shards (a
/// [`Dataset`](super::Dataset) lends them).
pub struct Contents<'a> {
    pub dir: &'a Path,
    pub meta: &'a Meta,
    pub shards: &'a [Shard],
    /// Global index of each shard's first scene, then the number of scenes.
    pub starts: &'a [usize],
}

impl Contents<'_> {
    fn dir(&self) -> &Path {
        self.dir
    }
    fn meta(&self) -> &Meta {
        self.meta
    }
    fn shards(&self) -> &[Shard] {
        self.shards
    }
    fn num_scenes(&self) -> usize {
        *self.starts.last().unwrap_or(&0)
    }
    fn num_views(&self) -> usize {
        self.meta.num_views
    }
    fn image_size(&self) -> (usize, usize) {
        (self.meta.image_size[0], self.meta.image_size[1])
    }
    fn has_semantic(&self) -> bool {
        self.meta.has_semantic
    }
    fn num_classes(&self) -> usize {
        self.meta.classes.len()
    }
    fn state_dim(&self) -> usize {
        self.meta.state_dim
    }
    fn action_dim(&self) -> usize {
        self.meta.action_dim
    }
    fn features_shape(&self) -> Option<(usize, usize, usize)> {
        self.meta.features_shape()
    }

    /// Shard `i`, its meta.json entry, and a collector for its problems.
    fn shard_and_collector(&self, i: usize) -> (&Shard, &ShardEntry, Collector<'_>) {
        let shard = &self.shards[i];
        let collector = Collector {
            path: shard.path(),
            start: self.starts[i],
            out: Vec::new(),
            counts: Vec::new(),
        };
        (shard, &self.meta.shards[i], collector)
    }
}

/// The episode number in a shard file name `.../episode-00042.safetensors`, if it has one.
fn episode_from_name(file: &str) -> Option<i64> {
    let name = file.rsplit(['/', '\\']).next()?;
    let stem = name.strip_suffix(".safetensors")?;
    let digits = stem.strip_prefix("episode-")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

impl Contents<'_> {
    /// Checks everything (shards in parallel) and returns all problems found: those of
    /// [`Dataset::index_report`] and of [`Dataset::content_problems`].
    pub fn validate(&self) -> Report {
        let mut report = self.index_report();
        let content: Vec<Vec<Problem>> = (0..self.shards().len())
            .into_par_iter()
            .map(|i| self.content_problems(i))
            .collect();
        report.problems.extend(content.into_iter().flatten());
        report
    }

    /// The checks [`Dataset::open`] runs, on the small tensors of every shard:
    /// - `cam_to_world`: finite, last row `0 0 0 1`, rotation orthonormal and `det = +1`
    ///   (within [`ROTATION_TOLERANCE`]);
    /// - `intrinsics`: finite, `fx, fy > 0`, zero skew, last row `0 0 1`, principal point inside
    ///   the image;
    /// - `state`, `action`, `reward` finite; `success` 0 or 1;
    /// - `episode`: one value per shard, equal to the number in the file name
    ///   (`episode-NNNNN.safetensors`) and to the header metadata `episode`, distinct across
    ///   shards and increasing in `meta.json` order; `step[i] = i`;
    /// - no tensor other than those of docs/datasets.md (as announced by meta);
    /// - meta: no more shards listed than `episodes`.
    pub fn index_report(&self) -> Report {
        let per_shard: Vec<(Vec<Problem>, Option<i32>)> = (0..self.shards().len())
            .into_par_iter()
            .map(|i| self.index_problems(i))
            .collect();
        let mut problems = Vec::new();
        let mut episodes: Vec<(i32, usize)> = Vec::new();
        for (i, (p, ep)) in per_shard.into_iter().enumerate() {
            problems.extend(p);
            if let Some(ep) = ep {
                if let Some(&(_, first)) = episodes.iter().find(|(e, _)| *e == ep) {
                    let message = format!(
                        "episode {ep} is also the episode of {}",
                        self.meta().shards[first].file
                    );
                    problems.push(Problem::whole(
                        self.shards()[i].path().to_path_buf(),
                        "episode",
                        message,
                    ));
                } else {
                    if let Some(&(prev, j)) = episodes.last() {
                        if ep < prev {
                            let message = format!(
                                "episode {ep} is listed after episode {prev} ({}); meta.json lists shards in episode order",
                                self.meta().shards[j].file
                            );
                            problems.push(Problem::whole(
                                self.shards()[i].path().to_path_buf(),
                                "episode",
                                message,
                            ));
                        }
                    }
                    episodes.push((ep, i));
                }
            }
        }
        if let Some(episodes) = self.meta().episodes {
            if self.shards().len() as u64 > episodes {
                let message = format!(
                    "{} shards listed, expected at most episodes = {episodes}",
                    self.shards().len()
                );
                problems.push(Problem::whole(
                    self.dir().join("meta.json"),
                    "shards",
                    message,
                ));
            }
        }
        Report {
            problems,
            shards_checked: self.shards().len(),
            scenes_checked: self.num_scenes(),
            dir: self.dir().to_path_buf(),
        }
    }

    /// [`Dataset::index_report`]'s problems of shard `i`, and its episode index when it has a
    /// single one.
    fn index_problems(&self, i: usize) -> (Vec<Problem>, Option<i32>) {
        let (shard, entry, mut c) = self.shard_and_collector(i);
        let n = entry.scenes;
        let v = self.num_views();
        let (h, w) = self.image_size();

        // Shapes were checked at open, so the typed views below cannot fail.
        if let Ok(poses) = shard.f32("cam_to_world") {
            for s in 0..n {
                for view in 0..v {
                    let m = &poses[(s * v + view) * 16..][..16];
                    if let Some(msg) = pose_problem(m) {
                        c.push("cam_to_world", Some(s), Some(view), msg);
                    }
                }
            }
        }
        if let Ok(ks) = shard.f32("intrinsics") {
            for s in 0..n {
                for view in 0..v {
                    let k = &ks[(s * v + view) * 9..][..9];
                    if let Some(msg) = intrinsics_problem(k, h, w) {
                        c.push("intrinsics", Some(s), Some(view), msg);
                    }
                }
            }
        }
        for (name, per) in [
            ("state", self.state_dim()),
            ("action", self.action_dim()),
            ("reward", 1),
        ] {
            if let Ok(x) = shard.f32(name) {
                for s in 0..n {
                    let row = &x[s * per..][..per];
                    if let Some(j) = row.iter().position(|x| !x.is_finite()) {
                        let at = if per > 1 {
                            format!(" at element {j}")
                        } else {
                            String::new()
                        };
                        c.push(
                            name,
                            Some(s),
                            None,
                            format!("expected finite values, found {}{at}", row[j]),
                        );
                    }
                }
            }
        }
        if let Ok(x) = shard.u8("success") {
            for (s, &b) in x.iter().enumerate() {
                if b > 1 {
                    c.push(
                        "success",
                        Some(s),
                        None,
                        format!("expected 0 or 1, found {b}"),
                    );
                }
            }
        }
        if let Some(f) = shard.metadata().get("format") {
            if f != super::meta::FORMAT {
                c.push(
                    "__metadata__",
                    None,
                    None,
                    format!(
                        "header metadata format is \"{f}\", expected \"{}\"",
                        super::meta::FORMAT
                    ),
                );
            }
        }
        let expected: Vec<&str> = expected_tensors(self.meta(), n)
            .iter()
            .map(|t| t.0)
            .collect();
        for name in shard.tensors().keys() {
            if !expected.contains(&name.as_str()) {
                c.push(
                    name,
                    None,
                    None,
                    "unexpected tensor (not in format v1, or not announced by meta.json)".into(),
                );
            }
        }

        let episode = self.check_indices(shard, &entry.file, &mut c);
        (c.finish(), episode)
    }

    /// The checks of a shard's bulk content, which read the whole file (run once per shard by
    /// [`Dataset::verify_shard`] before its scenes are used, and by [`Dataset::validate`]):
    /// sha256 against `meta.json` (streamed from the mapping); `semantic` class ids
    /// `< classes.len()`; `features` finite.
    pub fn content_problems(&self, i: usize) -> Vec<Problem> {
        let (shard, entry, mut c) = self.shard_and_collector(i);
        let n = entry.scenes;
        let v = self.num_views();
        let (h, w) = self.image_size();

        shard.advise_sequential();
        let sha = sha256_hex(shard.bytes());
        if sha != entry.sha256 {
            c.push(
                "file",
                None,
                None,
                format!(
                    "sha256 is {sha}, meta.json shards[{i}].sha256 expects {}",
                    entry.sha256
                ),
            );
        }

        if self.has_semantic() {
            if let Ok(sem) = shard.u8("semantic") {
                let classes = self.num_classes();
                for s in 0..n {
                    for view in 0..v {
                        let img = &sem[(s * v + view) * h * w..][..h * w];
                        let mut bad = img
                            .iter()
                            .enumerate()
                            .filter(|(_, &id)| id as usize >= classes);
                        if let Some((first, &id)) = bad.next() {
                            let more = bad.count();
                            c.push(
                                "semantic",
                                Some(s),
                                Some(view),
                                format!(
                                    "class id {id} at pixel (u={}, v={}) is not < {classes} (number of classes){}",
                                    first % w,
                                    first / w,
                                    if more > 0 { format!("; {more} more pixels out of range") } else { String::new() }
                                ),
                            );
                        }
                    }
                }
            }
        }
        if let Some((gh, gw, ch)) = self.features_shape() {
            if let Ok(x) = shard.f16_bits("features") {
                let per = gh * gw * ch;
                for s in 0..n {
                    for view in 0..v {
                        let f = &x[(s * v + view) * per..][..per];
                        if let Some(j) = f.iter().position(|&h| !f16_is_finite(h)) {
                            c.push(
                                "features",
                                Some(s),
                                Some(view),
                                format!(
                                    "expected finite values, found {} at element {j}",
                                    super::shard::f16_to_f32(f[j])
                                ),
                            );
                        }
                    }
                }
            }
        }

        c.finish()
    }

    fn check_indices(&self, shard: &Shard, file: &str, c: &mut Collector<'_>) -> Option<i32> {
        let mut single = None;
        if let Ok(ep) = shard.i32("episode") {
            if let Some(&first) = ep.first() {
                single = Some(first);
                for (s, &e) in ep.iter().enumerate() {
                    if e != first {
                        c.push("episode", Some(s), None, format!("expected {first} (one episode per shard, as at scene 0), found {e}"));
                        single = None;
                    }
                }
                if let Some(named) = episode_from_name(file) {
                    if named != first as i64 {
                        c.push(
                            "episode",
                            Some(0),
                            None,
                            format!("expected {named} (from the file name {file}), found {first}"),
                        );
                    }
                }
                if first < 0 {
                    c.push(
                        "episode",
                        Some(0),
                        None,
                        format!("expected a non-negative episode index, found {first}"),
                    );
                }
                if let Some(m) = shard.metadata().get("episode") {
                    if m.parse::<i64>().ok() != Some(first as i64) {
                        c.push("__metadata__", None, None, format!("header metadata episode is \"{m}\", the episode tensor holds {first}"));
                    }
                }
            }
        }
        if let Ok(st) = shard.i32("step") {
            for (s, &x) in st.iter().enumerate() {
                if x as i64 != s as i64 {
                    c.push(
                        "step",
                        Some(s),
                        None,
                        format!("expected {s} (the scene's index within its episode), found {x}"),
                    );
                }
            }
        }
        single
    }
}

/// Why a row-major 4x4 pose is not a rigid transform, if it is not.
fn pose_problem(m: &[f32]) -> Option<String> {
    if let Some(j) = m.iter().position(|x| !x.is_finite()) {
        return Some(format!(
            "expected finite values, found {} at [{}][{}]",
            m[j],
            j / 4,
            j % 4
        ));
    }
    let m: Vec<f64> = m.iter().map(|&x| x as f64).collect();
    let last = [m[12], m[13], m[14], m[15]];
    if last
        .iter()
        .zip([0.0, 0.0, 0.0, 1.0])
        .any(|(a, b)| (a - b).abs() > FIXED_ENTRY_TOLERANCE)
    {
        return Some(format!("expected last row [0, 0, 0, 1], found {last:?}"));
    }
    let r = |i: usize, j: usize| m[i * 4 + j];
    let mut worst = 0f64;
    for i in 0..3 {
        for j in 0..3 {
            let dot: f64 = (0..3).map(|k| r(k, i) * r(k, j)).sum();
            worst = worst.max((dot - if i == j { 1.0 } else { 0.0 }).abs());
        }
    }
    if worst > ROTATION_TOLERANCE {
        return Some(format!("rotation part is not orthonormal: max |R^T R - I| = {worst:.3e}, expected <= {ROTATION_TOLERANCE:e}"));
    }
    let det = r(0, 0) * (r(1, 1) * r(2, 2) - r(1, 2) * r(2, 1))
        - r(0, 1) * (r(1, 0) * r(2, 2) - r(1, 2) * r(2, 0))
        + r(0, 2) * (r(1, 0) * r(2, 1) - r(1, 1) * r(2, 0));
    // Orthonormal already, so det is +-1 up to the tolerance: only the sign is left to check.
    if det < 0.0 {
        return Some(format!(
            "rotation determinant is {det:.6}, expected +1 (a reflection, not a rotation)"
        ));
    }
    None
}

/// Why a row-major 3x3 intrinsics matrix for an `h x w` image is not sane, if it is not.
fn intrinsics_problem(k: &[f32], h: usize, w: usize) -> Option<String> {
    if let Some(j) = k.iter().position(|x| !x.is_finite()) {
        return Some(format!(
            "expected finite values, found {} at [{}][{}]",
            k[j],
            j / 3,
            j % 3
        ));
    }
    let (fx, fy, cx, cy) = (k[0], k[4], k[2], k[5]);
    if !(fx > 0.0 && fy > 0.0) {
        return Some(format!(
            "expected fx > 0 and fy > 0, found fx = {fx}, fy = {fy}"
        ));
    }
    let tol = FIXED_ENTRY_TOLERANCE as f32;
    if k[1].abs() > tol || k[3].abs() > tol {
        return Some(format!(
            "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]], found [0][1] = {}, [1][0] = {}",
            k[1], k[3]
        ));
    }
    if k[6].abs() > tol || k[7].abs() > tol || (k[8] - 1.0).abs() > tol {
        return Some(format!(
            "expected last row [0, 0, 1], found [{}, {}, {}]",
            k[6], k[7], k[8]
        ));
    }
    if !(0.0..=w as f32).contains(&cx) || !(0.0..=h as f32).contains(&cy) {
        return Some(format!("expected the principal point inside the {w}x{h} (W x H) image, found cx = {cx}, cy = {cy}"));
    }
    None
}

/// The tensors every shard holds: name, dtype and shape (as a function of meta and `n`).
pub(crate) fn expected_tensors(
    meta: &Meta,
    n: usize,
) -> Vec<(&'static str, Dtype, Vec<usize>, &'static str)> {
    let v = meta.num_views;
    let [h, w] = meta.image_size;
    let mut out = vec![
        ("rgb", Dtype::U8, vec![n, v, h, w, 3], "[n, V, H, W, 3]"),
        ("cam_to_world", Dtype::F32, vec![n, v, 4, 4], "[n, V, 4, 4]"),
        ("intrinsics", Dtype::F32, vec![n, v, 3, 3], "[n, V, 3, 3]"),
        (
            "state",
            Dtype::F32,
            vec![n, meta.state_dim],
            "[n, S] (S = state_dim)",
        ),
        (
            "action",
            Dtype::F32,
            vec![n, meta.action_dim],
            "[n, A] (A = action_dim)",
        ),
        ("reward", Dtype::F32, vec![n], "[n]"),
        ("success", Dtype::U8, vec![n], "[n]"),
        ("episode", Dtype::I32, vec![n], "[n]"),
        ("step", Dtype::I32, vec![n], "[n]"),
    ];
    if meta.has_semantic {
        out.insert(1, ("semantic", Dtype::U8, vec![n, v, h, w], "[n, V, H, W]"));
    }
    if let Some(f) = &meta.features {
        out.push((
            "features",
            Dtype::F16,
            vec![n, v, f.grid[0], f.grid[1], f.dim],
            "[n, V, Gh, Gw, C] (grid, dim from meta features)",
        ));
    }
    out
}

pub(crate) fn check_structure(meta: &Meta, index: usize, shard: &Shard) -> Result<()> {
    let path = shard.path();
    let n = meta.shards[index].scenes;
    for (name, dtype, shape, formula) in expected_tensors(meta, n) {
        let Some(info) = shard.info(name) else {
            return Err(Error::invalid(
                path,
                name,
                format!("tensor is missing: expected {dtype:?} {shape:?} {formula}"),
            ));
        };
        if info.dtype != dtype {
            return Err(Error::invalid(
                path,
                name,
                format!("expected dtype {dtype:?}, found {:?}", info.dtype),
            ));
        }
        if info.shape != shape {
            return Err(Error::invalid(
                path,
                name,
                format!("expected shape {shape:?} {formula}, n = {n} from meta.json shards[{index}].scenes; found {:?}", info.shape),
            ));
        }
        let align = match dtype {
            Dtype::F32 | Dtype::I32 => 4,
            Dtype::F16 => 2,
            _ => 1,
        };
        if info.start % align != 0 {
            return Err(Error::invalid(
                path,
                name,
                format!(
                    "data at byte offset {} is not aligned to {align} bytes",
                    info.start
                ),
            ));
        }
    }
    if !meta.has_semantic && shard.info("semantic").is_some() {
        return Err(Error::invalid(
            path,
            "semantic",
            "tensor is present but meta.json has_semantic is false",
        ));
    }
    if meta.features.is_none() && shard.info("features").is_some() {
        return Err(Error::invalid(
            path,
            "features",
            "tensor is present but meta.json features is null",
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn episode_names() {
        assert_eq!(
            episode_from_name("shards/episode-00042.safetensors"),
            Some(42)
        );
        assert_eq!(episode_from_name("shards/other.safetensors"), None);
        assert_eq!(episode_from_name("episode-.safetensors"), None);
    }

    #[test]
    fn pose_checks() {
        let id = [
            1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1., 0., 0., 0., 0., 1.,
        ];
        assert_eq!(pose_problem(&id), None);
        let mut m = id;
        m[0] = 1.01;
        assert!(pose_problem(&m).unwrap().contains("not orthonormal"));
        let mut m = id;
        m[0] = -1.0;
        assert!(pose_problem(&m).unwrap().contains("determinant"));
        let mut m = id;
        m[7] = f32::NAN;
        assert!(pose_problem(&m).unwrap().contains("at [1][3]"));
        let mut m = id;
        m[12] = 0.5;
        assert!(pose_problem(&m).unwrap().contains("last row"));
    }

    #[test]
    fn intrinsics_checks() {
        let k = [100., 0., 32., 0., 100., 32., 0., 0., 1.];
        assert_eq!(intrinsics_problem(&k, 64, 64), None);
        let mut b = k;
        b[4] = 0.0;
        assert!(intrinsics_problem(&b, 64, 64).unwrap().contains("fy > 0"));
        let mut b = k;
        b[8] = 2.0;
        assert!(intrinsics_problem(&b, 64, 64).unwrap().contains("last row"));
        assert!(intrinsics_problem(&k, 16, 16)
            .unwrap()
            .contains("principal point"));
    }

    #[test]
    fn sha256_of_empty_and_abc() {
        assert_eq!(
            sha256_hex(b""),
            "e3b0c44298fc1c149afbf4c8996fb92427ae41e4649b934ca495991b7852b855"
        );
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}
