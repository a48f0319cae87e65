//! The reading loop: files, `xf` blocks and arrays, includes, objects, entity dispatch, and
//! the assembly of the scene.
//!
//! The loop is an explicit stack of frames (no recursion, so deep nesting cannot overflow the
//! thread's stack):
//!
//! * a *run* frame executes a range of logical lines of one lexed file: a whole file (main or
//!   include), or the body of one `xf` instance;
//! * an *xf* frame steps through the instances of an `xf` line or of an `i` line with
//!   transform arguments, pushing for each the instance transform (inner first: the
//!   instance's transform, then the enclosing total), the instance's object name for arrays
//!   (`a2`, `a1.3`), and a run frame over the body. The body of an array is replayed from the
//!   lexed lines once per instance, as the reference parser re-reads the file (MGF-NOTES §7.4).
//!
//! Balancing: a bare `xf` ends the body of the `xf` it lexically matches in the same file,
//! so an `xf` without a match and a bare `xf` without an open one are errors. An `o` pop may
//! not reach below the objects the current file (or array instance) started with, every
//! file must close the objects it opened, and an array body must close the objects it opened
//! before its closing `xf`. (Outside arrays, `o` and `xf` may overlap, as `graz.mgf` does.)

use std::collections::{HashMap, HashSet};
use std::fmt::Display;
use std::rc::Rc;

use super::context::{Contexts, MaterialCtx, MaterialKey, Tint, Vertex, material_key};
use super::include;
use super::lexer::{self, Lexed};
use super::transform::{Transform, XfSpec, parse_xf};
use super::{FileSource, MgfError, MgfOptions};
use crate::scene::surface::ShapeError;
use crate::scene::{Diagnostic, Loaded, Material, Scene, Shape, Surface};

/// Warnings kept at most; further ones are counted in one final warning.
const MAX_WARNINGS: usize = 10_000;

/// Longest surface name built from the object stack, in bytes (see [`joined_name`]).
const MAX_NAME_BYTES: usize = 256;

/// Entity lines (and array instances) one read may execute at least, whatever
/// `max_surfaces` says.
const MIN_LINE_BUDGET: u64 = 4_000_000;

/// Entity lines (and array instances) allowed per permitted surface: arrays and includes
/// replay lines. Real scenes need about 3.
const LINES_PER_SURFACE: u64 = 8;

/// A lexed file and its names.
pub(super) struct FileData {
    /// Normalised path inside the source.
    pub path: String,
    /// Name for diagnostics, relative to the main file's folder.
    pub name: String,
    /// The logical lines.
    pub lexed: Lexed,
}

/// Where an entity is: file name, line and keyword, for messages.
pub(super) struct Here<'a> {
    /// File name for diagnostics.
    pub file: &'a str,
    /// 1-based line.
    pub line: u32,
    /// The entity keyword.
    pub keyword: &'a str,
}

impl Here<'_> {
    /// An error "keyword: message" at this line.
    pub fn fail(&self, message: impl Display) -> MgfError {
        MgfError::new(self.file, self.line, format!("{}: {message}", self.keyword))
    }

    /// An error whose message already names the entity.
    pub fn raw(&self, message: impl Display) -> MgfError {
        MgfError::new(self.file, self.line, message.to_string())
    }

    /// A warning "keyword: message" at this line.
    pub fn diag(&self, message: impl Display) -> Diagnostic {
        Diagnostic {
            file: self.file.to_string(),
            line: self.line,
            message: format!("{}: {message}", self.keyword),
        }
    }
}

/// Attaches a place to a `Result<T, String>`.
pub(super) trait At<T> {
    /// Turns the error message into an [`MgfError`] at `here`.
    fn at(self, here: &Here) -> Result<T, MgfError>;
}

impl<T> At<T> for Result<T, String> {
    fn at(self, here: &Here) -> Result<T, MgfError> {
        self.map_err(|m| here.fail(m))
    }
}

/// One pushed object name and the line that pushed it.
struct Object {
    name: String,
    line: u32,
}

/// What a run frame is reading.
#[derive(Clone, Copy, PartialEq, Eq)]
enum RunKind {
    /// A whole file.
    File,
    /// One instance of an array body.
    Array,
    /// The body of an `xf` without arrays.
    Plain,
}

/// Executes lines `pos..end` of `file`.
struct Run {
    file: Rc<FileData>,
    pos: usize,
    end: usize,
    /// Object pops may not go below this depth.
    floor: usize,
    kind: RunKind,
}

/// What an xf frame repeats.
enum Body {
    /// Lines `start..end` of the file holding the `xf` line.
    Lines { start: usize, end: usize },
    /// A whole included file.
    Include(Rc<FileData>),
}

/// Steps through the instances of one `xf` (or `i` with transform arguments).
struct XfBlock {
    spec: XfSpec,
    dims: Vec<u64>,
    /// Indices of the next instance; `None` when done.
    next: Option<Vec<u64>>,
    /// An instance is running (its transform and name are pushed).
    active: bool,
    array: bool,
    /// The total transform around the block.
    outer: Transform,
    /// The array multiplier around the block.
    outer_multiplier: u64,
    /// Object floor of the enclosing run (kept by plain bodies).
    floor: usize,
    body: Body,
    /// The file and line of the `xf`/`i` line.
    file: Rc<FileData>,
    line: u32,
}

enum Frame {
    Run(Run),
    Xf(Box<XfBlock>),
}

/// The reader's state.
pub(super) struct Reader<'s> {
    source: &'s dyn FileSource,
    pub(super) opts: &'s MgfOptions,
    /// Normalised path of the main file.
    main: String,
    files: HashMap<String, Rc<FileData>>,
    /// Normalised paths of the files being read, outermost first.
    include_chain: Vec<String>,
    pub(super) vertices: Contexts<Vertex>,
    pub(super) colours: Contexts<Tint>,
    pub(super) materials: Contexts<MaterialCtx>,
    objects: Vec<Object>,
    /// The joined object names, while the stack is unchanged.
    object_name: Option<String>,
    /// The total transform in force.
    pub(super) transform: Transform,
    /// Product of the instance counts of the enclosing arrays.
    multiplier: u64,
    executed: u64,
    line_budget: u64,
    out_materials: Vec<Material>,
    material_index: HashMap<MaterialKey, u32>,
    pub(super) surfaces: Vec<Surface>,
    warnings: Vec<Diagnostic>,
    suppressed: usize,
    warned: HashSet<String>,
}

/// Reads `main` from `source` (see [`super::read_source`]).
pub(super) fn read(
    main: &str,
    source: &dyn FileSource,
    opts: &MgfOptions,
) -> Result<Loaded, MgfError> {
    let main_path = include::normalise_main(main).map_err(|m| MgfError::new(main, 0, m))?;
    let mut r = Reader {
        source,
        opts,
        main: main_path.clone(),
        files: HashMap::new(),
        include_chain: Vec::new(),
        vertices: Contexts::new("vertex"),
        colours: Contexts::new("colour"),
        materials: Contexts::new("material"),
        objects: Vec::new(),
        object_name: None,
        transform: Transform::IDENTITY,
        multiplier: 1,
        executed: 0,
        line_budget: MIN_LINE_BUDGET
            .max(LINES_PER_SURFACE.saturating_mul(opts.max_surfaces as u64)),
        out_materials: Vec::new(),
        material_index: HashMap::new(),
        surfaces: Vec::new(),
        warnings: Vec::new(),
        suppressed: 0,
        warned: HashSet::new(),
    };
    let name = include::display_name(&main_path, &main_path);
    let bytes = source
        .read(&main_path)
        .map_err(|e| MgfError::new(&name, 0, format!("cannot open: {e}")))?;
    let file = r.lex_file(&main_path, bytes)?;
    r.include_chain.push(main_path);
    let end = file.lexed.len();
    let mut frames = vec![Frame::Run(Run {
        file,
        pos: 0,
        end,
        floor: 0,
        kind: RunKind::File,
    })];
    r.run(&mut frames)?;
    r.finish(&name)
}

impl Reader<'_> {
    // ---------------------------------------------------------------- the loop

    fn run(&mut self, frames: &mut Vec<Frame>) -> Result<(), MgfError> {
        loop {
            let Some(top) = frames.last_mut() else {
                return Ok(());
            };
            match top {
                Frame::Run(run) if run.pos < run.end => {
                    let i = run.pos;
                    run.pos += 1;
                    let file = Rc::clone(&run.file);
                    let floor = run.floor;
                    self.spend(&file, file.lexed.line(i).number)?;
                    self.entity(&file, i, floor, frames)?;
                }
                Frame::Run(_) => {
                    if let Some(Frame::Run(run)) = frames.pop() {
                        self.end_run(&run)?;
                    }
                }
                Frame::Xf(_) => self.step_xf(frames)?,
            }
        }
    }

    /// Counts one executed line or array instance against the budget.
    fn spend(&mut self, file: &FileData, line: u32) -> Result<(), MgfError> {
        self.executed += 1;
        if self.executed.is_multiple_of(super::CANCEL_CHECK_LINES)
            && let Err(c) = self.opts.cancel.state()
        {
            return Err(MgfError::new(
                &file.name,
                line,
                format!("reading stopped: {c}"),
            ));
        }
        if self.executed > self.line_budget {
            return Err(MgfError::new(
                &file.name,
                line,
                format!(
                    "the scene expands to more than {} entity lines and array instances \
                     (arrays or includes too large)",
                    self.line_budget
                ),
            ));
        }
        Ok(())
    }

    /// Checks object balance at the end of a run frame.
    fn end_run(&mut self, run: &Run) -> Result<(), MgfError> {
        if self.objects.len() > run.floor {
            let o = &self.objects[run.floor];
            let message = match run.kind {
                RunKind::File => format!(
                    "o: object '{}' is never closed (end of file {})",
                    o.name, run.file.name
                ),
                _ => format!(
                    "o: object '{}' opened inside an xf array is not closed before the \
                     array's closing xf",
                    o.name
                ),
            };
            if run.kind != RunKind::Plain {
                return Err(MgfError::new(&run.file.name, o.line, message));
            }
        }
        if run.kind == RunKind::File {
            self.include_chain.pop();
        }
        Ok(())
    }

    /// Ends the running instance of the xf frame on top, starts the next one or pops it.
    fn step_xf(&mut self, frames: &mut Vec<Frame>) -> Result<(), MgfError> {
        let Some(Frame::Xf(x)) = frames.last_mut() else {
            return Ok(());
        };
        if x.active {
            if x.array {
                self.pop_object();
            }
            self.transform = x.outer;
            x.active = false;
        }
        let Some(indices) = x.next.take() else {
            self.multiplier = x.outer_multiplier;
            frames.pop();
            return Ok(());
        };
        x.next = advance(&indices, &x.dims);
        let file = Rc::clone(&x.file);
        self.spend(&file, x.line)?;
        let fail = |m: &str| MgfError::new(&x.file.name, x.line, m.to_string());
        let instance = x
            .spec
            .instance(&indices)
            .ok_or_else(|| fail("xf: array instance out of range"))?;
        let total = instance.transform.then(&x.outer);
        if !total.is_finite() {
            return Err(fail(
                "xf: the transform combined with the enclosing ones overflows",
            ));
        }
        self.transform = total;
        x.active = true;
        let array = x.array;
        let line = x.line;
        if array {
            self.push_object(instance.name, line);
        }
        let floor = if array { self.objects.len() } else { x.floor };
        let run = match &x.body {
            Body::Lines { start, end } => Run {
                file: Rc::clone(&x.file),
                pos: *start,
                end: *end,
                floor,
                kind: if array {
                    RunKind::Array
                } else {
                    RunKind::Plain
                },
            },
            Body::Include(f) => {
                self.include_chain.push(f.path.clone());
                Run {
                    file: Rc::clone(f),
                    pos: 0,
                    end: f.lexed.len(),
                    floor: self.objects.len(),
                    kind: RunKind::File,
                }
            }
        };
        frames.push(Frame::Run(run));
        Ok(())
    }

    // ---------------------------------------------------------------- dispatch

    fn entity(
        &mut self,
        file: &Rc<FileData>,
        i: usize,
        floor: usize,
        frames: &mut Vec<Frame>,
    ) -> Result<(), MgfError> {
        let line = file.lexed.line(i);
        let keyword = line.keyword();
        let args = line.args();
        let here = Here {
            file: &file.name,
            line: line.number,
            keyword,
        };
        match keyword {
            "xf" => self.e_xf(file, i, &args, &here, floor, frames),
            "i" => self.e_i(file, &args, &here, frames),
            "o" => self.e_o(&args, &here, floor),
            "ies" => {
                let key = format!("{}\0ies", file.name);
                self.warn_once(
                    key,
                    here.diag("IES luminaire files are unsupported; entity skipped"),
                );
                Ok(())
            }
            "c" => self.e_c(&args, &here),
            "cxy" => self.e_cxy(&args, &here),
            "cspec" => self.e_cspec(&args, &here),
            "cct" => self.e_cct(&args, &here),
            "cmix" => self.e_cmix(&args, &here),
            "m" => self.e_m(&args, &here),
            "sides" => self.e_sides(&args, &here),
            "rd" | "td" | "ed" => self.e_diffuse(&args, &here),
            "rs" | "ts" => self.e_specular(&args, &here),
            "ir" => self.e_ir(&args, &here),
            "v" => self.e_v(&args, &here),
            "p" => self.e_p(&args, &here),
            "n" => self.e_n(&args, &here),
            "f" => self.e_f(&args, &here),
            "fh" => self.e_fh(&args, &here),
            "sph" => self.e_sph(&args, &here),
            "cyl" => self.e_cyl(&args, &here),
            "cone" => self.e_cone(&args, &here),
            "ring" | "torus" => self.e_ring_torus(&args, &here),
            "prism" => self.e_prism(&args, &here),
            _ => {
                let key = format!("{}\0unknown\0{keyword}", file.name);
                let shown: String = keyword.chars().take(80).collect();
                let d = Diagnostic {
                    file: file.name.clone(),
                    line: line.number,
                    message: format!("unknown entity '{shown}' ignored (warned once per file)"),
                };
                self.warn_once(key, d);
                Ok(())
            }
        }
    }

    // ---------------------------------------------------------------- xf, i, o

    fn e_xf(
        &mut self,
        file: &Rc<FileData>,
        i: usize,
        args: &[&str],
        here: &Here,
        floor: usize,
        frames: &mut Vec<Frame>,
    ) -> Result<(), MgfError> {
        if args.is_empty() {
            return Err(here.fail("unmatched close: no 'xf' with arguments is open in this file"));
        }
        let spec = parse_xf(args).map_err(|e| here.raw(e))?;
        check_stop(&spec, here)?;
        let Some(close) = file.lexed.close_of(i) else {
            return Err(here.fail(format!(
                "never closed: no matching bare 'xf' follows in file {}",
                file.name
            )));
        };
        if let Some(Frame::Run(run)) = frames.last_mut() {
            run.pos = close + 1;
        }
        self.push_xf(
            spec,
            Body::Lines {
                start: i + 1,
                end: close,
            },
            file,
            here,
            floor,
            frames,
        )
    }

    fn push_xf(
        &mut self,
        spec: XfSpec,
        body: Body,
        file: &Rc<FileData>,
        here: &Here,
        floor: usize,
        frames: &mut Vec<Frame>,
    ) -> Result<(), MgfError> {
        let count = spec.instance_count();
        let multiplier = self.multiplier.saturating_mul(count);
        if count > 1 && multiplier > self.opts.max_surfaces as u64 {
            return Err(here.fail(format!(
                "array of {count} instances ({multiplier} with the enclosing arrays) exceeds \
                 the limit of {} surfaces",
                self.opts.max_surfaces
            )));
        }
        let dims = spec.dimensions();
        frames.push(Frame::Xf(Box::new(XfBlock {
            next: Some(vec![0; dims.len()]),
            dims,
            array: spec.is_array(),
            spec,
            active: false,
            outer: self.transform,
            outer_multiplier: self.multiplier,
            floor,
            body,
            file: Rc::clone(file),
            line: here.line,
        })));
        self.multiplier = multiplier;
        Ok(())
    }

    fn e_i(
        &mut self,
        file: &Rc<FileData>,
        args: &[&str],
        here: &Here,
        frames: &mut Vec<Frame>,
    ) -> Result<(), MgfError> {
        let Some(&target) = args.first() else {
            return Err(here.fail("expects a file name"));
        };
        let path = include::resolve(&file.path, target).at(here)?;
        if let Some(k) = self.include_chain.iter().position(|p| *p == path) {
            let mut chain: Vec<String> = self.include_chain[k..]
                .iter()
                .map(|p| include::display_name(&self.main, p))
                .collect();
            chain.push(include::display_name(&self.main, &path));
            return Err(here.fail(format!("include cycle: {}", chain.join(" -> "))));
        }
        if self.include_chain.len() > self.opts.max_include_depth {
            return Err(here.fail(format!(
                "includes nested more than {} deep",
                self.opts.max_include_depth
            )));
        }
        let data = self.load(&path, target, here)?;
        let xf_args = &args[1..];
        if xf_args.is_empty() {
            self.include_chain.push(path);
            let end = data.lexed.len();
            frames.push(Frame::Run(Run {
                file: data,
                pos: 0,
                end,
                floor: self.objects.len(),
                kind: RunKind::File,
            }));
            return Ok(());
        }
        let spec = parse_xf(xf_args).map_err(|e| here.fail(e))?;
        check_stop(&spec, here)?;
        let floor = self.objects.len();
        self.push_xf(spec, Body::Include(data), file, here, floor, frames)
    }

    /// Loads (or recalls) the lexed file at normalised `path`.
    fn load(&mut self, path: &str, written: &str, here: &Here) -> Result<Rc<FileData>, MgfError> {
        if let Some(f) = self.files.get(path) {
            return Ok(Rc::clone(f));
        }
        let bytes = self
            .source
            .read(path)
            .map_err(|e| here.fail(format!("cannot open '{written}': {e}")))?;
        self.lex_file(path, bytes)
    }

    fn lex_file(&mut self, path: &str, bytes: Vec<u8>) -> Result<Rc<FileData>, MgfError> {
        let name = include::display_name(&self.main, path);
        let lexed = lexer::lex(bytes).map_err(|e| MgfError::new(&name, e.line, e.message))?;
        let data = Rc::new(FileData {
            path: path.to_string(),
            name,
            lexed,
        });
        self.files.insert(path.to_string(), Rc::clone(&data));
        Ok(data)
    }

    fn e_o(&mut self, args: &[&str], here: &Here, floor: usize) -> Result<(), MgfError> {
        match args {
            [] => {
                if self.objects.len() <= floor {
                    return Err(here.fail(
                        "unmatched close: no object opened in this file (or array instance) \
                         is open",
                    ));
                }
                self.pop_object();
            }
            [name] => self.push_object(name.to_string(), here.line),
            _ => {
                return Err(here.fail(format!(
                    "expects at most 1 argument (a name), got {}",
                    args.len()
                )));
            }
        }
        Ok(())
    }

    fn push_object(&mut self, mut name: String, line: u32) {
        if name.len() > MAX_NAME_BYTES {
            let mut cut = MAX_NAME_BYTES;
            while !name.is_char_boundary(cut) {
                cut -= 1;
            }
            name.truncate(cut);
            name.push('…');
        }
        self.objects.push(Object { name, line });
        self.object_name = None;
    }

    fn pop_object(&mut self) {
        self.objects.pop();
        self.object_name = None;
    }

    // ---------------------------------------------------------------- output

    /// Adds a surface with the current material and object name; a shape that fails
    /// [`Shape::validate`] is skipped with a warning.
    ///
    /// # Errors
    /// More than `max_surfaces` surfaces, or a material that cannot be made valid.
    pub(super) fn emit(&mut self, shape: Shape, here: &Here) -> Result<(), MgfError> {
        match shape.validate() {
            Ok(()) => {}
            // A polygon that cannot be triangulated is refused, not skipped: it is either
            // past a size limit or not a surface at all (a contour wound around twice).
            Err(ShapeError::Polygon(e)) => return Err(here.fail(e)),
            Err(e) => {
                self.warn(here.diag(format!("{} skipped (degenerate): {e}", shape.kind())));
                return Ok(());
            }
        }
        if self.surfaces.len() >= self.opts.max_surfaces {
            return Err(here.fail(format!(
                "the scene has more than {} surfaces (the max_surfaces limit)",
                self.opts.max_surfaces
            )));
        }
        let material = self.resolve_material(here)?;
        if self.object_name.is_none() && !self.objects.is_empty() {
            self.object_name = Some(joined_name(&self.objects));
        }
        let name = match &self.object_name {
            Some(n) => n.clone(),
            None => self.out_materials[material as usize].name.clone(),
        };
        self.surfaces.push(Surface {
            name,
            material,
            shape,
        });
        Ok(())
    }

    /// Index of the output material for a snapshot of the current material context.
    fn resolve_material(&mut self, here: &Here) -> Result<u32, MgfError> {
        if let Some(i) = self.materials.current().resolved {
            return Ok(i);
        }
        let name = self
            .materials
            .current_name()
            .unwrap_or("(unnamed)")
            .to_string();
        let ctx = self.materials.current();
        let mut m = ctx.to_material(&name);
        let before = m.energy_sum().max_element();
        let scaled = m.conserve_energy();
        let warned = ctx.sum_warned;
        m.validate()
            .map_err(|e| here.fail(format!("invalid material: {e}")))?;
        let key = material_key(&m);
        let index = match self.material_index.get(&key) {
            Some(&i) => i,
            None => {
                let i = self.out_materials.len() as u32;
                self.out_materials.push(m);
                self.material_index.insert(key, i);
                if let (Some(k), false) = (scaled, warned) {
                    self.warn(here.diag(format!(
                        "material '{name}': rd + td + rs + ts reaches {before:.6} in an RGB \
                         channel after colour conversion; scaled by {k:.6} to conserve energy"
                    )));
                }
                i
            }
        };
        self.materials.current_mut().resolved = Some(index);
        Ok(index)
    }

    /// Records a warning.
    pub(super) fn warn(&mut self, d: Diagnostic) {
        if self.warnings.len() < MAX_WARNINGS {
            self.warnings.push(d);
        } else {
            self.suppressed += 1;
        }
    }

    /// Records a warning unless one with the same `key` was recorded.
    pub(super) fn warn_once(&mut self, key: String, d: Diagnostic) {
        if self.warned.insert(key) {
            self.warn(d);
        }
    }

    fn finish(mut self, main_name: &str) -> Result<Loaded, MgfError> {
        if self.surfaces.is_empty() {
            self.warn(Diagnostic {
                file: main_name.to_string(),
                line: 0,
                message: "no surfaces: the scene is empty".into(),
            });
        }
        if self.suppressed > 0 {
            self.warnings.push(Diagnostic {
                file: main_name.to_string(),
                line: 0,
                message: format!("{} more warnings suppressed", self.suppressed),
            });
        }
        crate::scene::make_material_names_unique(&mut self.out_materials);
        let scene = Scene::new(self.out_materials, self.surfaces, Vec::new(), Vec::new())
            .map_err(|e| MgfError::new(main_name, 0, format!("invalid scene: {e}")))?;
        Ok(Loaded {
            scene,
            warnings: self.warnings,
        })
    }
}

/// The object names joined with `/`, outermost first. Past [`MAX_NAME_BYTES`] only the
/// innermost names are kept, after a leading `…/`, so that deep nesting costs neither time
/// nor memory per surface.
fn joined_name(objects: &[Object]) -> String {
    let mut parts: Vec<&str> = Vec::new();
    let mut len = 0;
    for o in objects.iter().rev() {
        if len + o.name.len() + 1 > MAX_NAME_BYTES && !parts.is_empty() {
            parts.push("…");
            break;
        }
        len += o.name.len() + 1;
        parts.push(&o.name);
    }
    parts.reverse();
    parts.join("/")
}

/// Refuses a transform list that `-s 0` cut short (the reference parser's "argument type
/// error").
fn check_stop(spec: &XfSpec, here: &Here) -> Result<(), MgfError> {
    match spec.stopped_at() {
        Some(k) => Err(here.fail(format!(
            "'-s 0' (transform argument {}) is not allowed: a scale must not be 0",
            k + 1
        ))),
        None => Ok(()),
    }
}

/// The next array indices after `indices` (last dimension fastest); `None` after the last.
fn advance(indices: &[u64], dims: &[u64]) -> Option<Vec<u64>> {
    let mut next = indices.to_vec();
    for d in (0..next.len()).rev() {
        next[d] += 1;
        if next[d] < dims[d] {
            return Some(next);
        }
        next[d] = 0;
    }
    None
}
