//! PHYRE ball-tier task data: decoding of the shipped `assets/phyre/tasks.bin`
//! (format documented in `assets/phyre/convert.py`), folds and the default
//! action set.

use std::collections::HashMap;
use std::sync::OnceLock;

use super::Action;
use crate::sim::SimError;

/// Scene width and height in pixels.
pub const SCENE_SIZE: usize = 256;

/// The shipped task file (all 2500 ball-tier tasks of PHYRE 0.2.2).
pub static TASKS_BIN: &[u8] = include_bytes!("../../../assets/phyre/tasks.bin");
/// The first 10 000 actions of PHYRE's default ball action set (30 000 LE f32).
pub static ACTIONS_10K_BIN: &[u8] = include_bytes!("../../../assets/phyre/actions_10k.bin");
/// PHYRE colour indices (`shared.Color`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u8)]
pub enum Color {
    White = 0,
    Red = 1,
    Green = 2,
    Blue = 3,
    Purple = 4,
    Gray = 5,
    Black = 6,
    LightRed = 7,
}

/// A colour reads as its RGB triple, as it is drawn.
impl serde::Serialize for Color {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        self.rgb().serialize(s)
    }
}

impl Color {
    /// From a PHYRE colour index.
    pub fn from_id(id: u8) -> Option<Color> {
        Some(match id {
            0 => Color::White,
            1 => Color::Red,
            2 => Color::Green,
            3 => Color::Blue,
            4 => Color::Purple,
            5 => Color::Gray,
            6 => Color::Black,
            7 => Color::LightRed,
            _ => return None,
        })
    }
    /// PHYRE colour index.
    pub fn id(self) -> u8 {
        self as u8
    }
    /// RGB of `phyre/vis.py` `WAD_COLORS`.
    pub fn rgb(self) -> [u8; 3] {
        PALETTE[self as usize]
    }
}

/// RGB palette indexed by PHYRE colour index.
pub const PALETTE: [[u8; 3]; 8] = [
    [255, 255, 255],
    [243, 79, 70],
    [107, 206, 187],
    [24, 119, 242],
    [75, 74, 164],
    [185, 202, 210],
    [0, 0, 0],
    [252, 223, 227],
];

/// PHYRE `ShapeType`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[repr(u8)]
pub enum ShapeType {
    Undefined = 0,
    Ball = 1,
    Bar = 2,
    Jar = 3,
    StandingSticks = 4,
}

impl ShapeType {
    fn from_id(id: u8) -> Option<ShapeType> {
        Some(match id {
            0 => ShapeType::Undefined,
            1 => ShapeType::Ball,
            2 => ShapeType::Bar,
            3 => ShapeType::Jar,
            4 => ShapeType::StandingSticks,
            _ => return None,
        })
    }
}

/// One convex shape of a body, in pixels relative to the body origin (unrotated).
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Shape {
    Circle {
        radius: f64,
    },
    /// Strictly convex, counter-clockwise.
    Polygon {
        vertices: Vec<[f64; 2]>,
    },
}

/// A scene body (PHYRE thrift `Body`), pixels, y up.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Body {
    pub dynamic: bool,
    pub color: Color,
    pub shape_type: ShapeType,
    /// PHYRE's `diameter` field (pixels), used by the featurisation.
    pub diameter: f64,
    pub position: [f64; 2],
    /// Radians, counter-clockwise.
    pub angle: f64,
    pub shapes: Vec<Shape>,
    pub is_wall: bool,
}

impl Body {
    /// A dynamic red ball, the body PHYRE builds from a user action.
    pub fn user_ball(x: f64, y: f64, radius: f64) -> Body {
        Body {
            dynamic: true,
            color: Color::Red,
            shape_type: ShapeType::Ball,
            diameter: 2.0 * radius,
            position: [x, y],
            angle: 0.0,
            shapes: vec![Shape::Circle { radius }],
            is_wall: false,
        }
    }

    /// Centre of mass in body coordinates (pixels): area-weighted centroid of
    /// all shapes. PHYRE's featurisation uses it for jars.
    pub fn local_center_of_mass(&self) -> [f64; 2] {
        let (mut a, mut cx, mut cy) = (0.0, 0.0, 0.0);
        for s in &self.shapes {
            match s {
                Shape::Circle { radius } => {
                    let ar = std::f64::consts::PI * radius * radius;
                    a += ar;
                }
                Shape::Polygon { vertices } => {
                    let n = vertices.len();
                    for i in 0..n {
                        let [x0, y0] = vertices[i];
                        let [x1, y1] = vertices[(i + 1) % n];
                        let c = x0 * y1 - x1 * y0;
                        a += c / 2.0;
                        cx += (x0 + x1) * c / 6.0;
                        cy += (y0 + y1) * c / 6.0;
                    }
                }
            }
        }
        if a == 0.0 {
            [0.0, 0.0]
        } else {
            [cx / a, cy / a]
        }
    }
}

/// A task's goal: `body1` must be TOUCHING `body2` (indices into `bodies`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct Goal {
    pub body1: usize,
    pub body2: usize,
    /// PHYRE `SpatialRelationship` id (6 = TOUCHING for every ball-tier task).
    pub relation: u8,
}

/// PHYRE relation id of TOUCHING.
pub const RELATION_TOUCHING: u8 = 6;

/// A PHYRE ball-tier task.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct PhyreTask {
    /// `"TTTTT:III"`.
    pub task_id: String,
    /// `"TTTTT"`.
    pub template_id: String,
    /// PHYRE instance number (not contiguous within a template).
    pub instance: u16,
    /// Rank of this task among its template's ids sorted as strings (0..99).
    pub position_in_template: u8,
    /// The goal description shown to people.
    pub description: String,
    pub goal: Goal,
    /// PHYRE's `has_solutions` flag.
    pub has_solutions: bool,
    /// Scene bodies, walls (0..3) first, in PHYRE order.
    pub bodies: Vec<Body>,
}

impl PhyreTask {
    /// True when both goal bodies are single circles (PHYRE's 0.1 px special case).
    pub fn is_two_ball_goal(&self) -> bool {
        let one_circle = |i: usize| {
            self.bodies
                .get(i)
                .is_some_and(|b| b.shapes.len() == 1 && matches!(b.shapes[0], Shape::Circle { .. }))
        };
        self.goal.relation == RELATION_TOUCHING
            && one_circle(self.goal.body1)
            && one_circle(self.goal.body2)
    }
}

/// A template: id and goal description.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Template {
    pub id: String,
    pub description: String,
}

/// All tasks, in PHYRE order (template, then instance).
#[derive(Debug, Clone)]
pub struct TaskSet {
    pub tasks: Vec<PhyreTask>,
    pub templates: Vec<Template>,
    index: HashMap<String, usize>,
}

impl TaskSet {
    /// The task with this id (`"00000:000"`).
    pub fn get(&self, id: &str) -> Result<&PhyreTask, SimError> {
        self.index.get(id).map(|&i| &self.tasks[i]).ok_or_else(|| {
            SimError::UnknownTask(format!("{id:?} is not a PHYRE ball-tier task id"))
        })
    }
    /// Number of tasks.
    pub fn len(&self) -> usize {
        self.tasks.len()
    }
    /// True when there is no task.
    pub fn is_empty(&self) -> bool {
        self.tasks.is_empty()
    }
    /// Iterate over the tasks.
    pub fn iter(&self) -> std::slice::Iter<'_, PhyreTask> {
        self.tasks.iter()
    }
    /// Tasks of one template, in PHYRE order.
    pub fn template_tasks<'a>(
        &'a self,
        template_id: &'a str,
    ) -> impl Iterator<Item = &'a PhyreTask> + 'a {
        self.tasks
            .iter()
            .filter(move |t| t.template_id == template_id)
    }
}

/// The shipped task set, decoded once.
pub fn load_tasks() -> Result<&'static TaskSet, SimError> {
    static SET: OnceLock<Result<TaskSet, SimError>> = OnceLock::new();
    SET.get_or_init(|| parse_tasks(TASKS_BIN))
        .as_ref()
        .map_err(Clone::clone)
}

/// [`crate::bytes::Reader`] whose short reads are task-file errors.
struct Reader<'a>(crate::bytes::Reader<'a>);

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], SimError> {
        let (at, len) = (self.0.pos(), self.0.len());
        self.0
            .take(n)
            .ok_or_else(|| bad(format!("truncated at byte {at} (wanted {n} more of {len})")))
    }
    fn u8(&mut self) -> Result<u8, SimError> {
        Ok(self.take(1)?[0])
    }
    fn u16(&mut self) -> Result<u16, SimError> {
        Ok(u16::from_le_bytes([self.u8()?, self.u8()?]))
    }
    fn u32(&mut self) -> Result<u32, SimError> {
        Ok(u32::from_le_bytes(
            self.take(4)?.try_into().unwrap_or_default(),
        ))
    }
    fn str(&mut self, n: usize) -> Result<String, SimError> {
        let b = self.take(n)?;
        String::from_utf8(b.to_vec())
            .map_err(|_| SimError::BadTaskFile("string is not UTF-8".into()))
    }
}

fn bad(msg: impl Into<String>) -> SimError {
    SimError::BadTaskFile(msg.into())
}

fn read_body(r: &mut Reader, values: &[f64], is_wall: bool) -> Result<Body, SimError> {
    let val = |r: &mut Reader| -> Result<f64, SimError> {
        let i = r.u16()? as usize;
        values
            .get(i)
            .copied()
            .ok_or_else(|| bad(format!("value index {i} out of range")))
    };
    let flags = r.u8()?;
    let color = Color::from_id((flags >> 1) & 7).ok_or_else(|| bad("bad colour"))?;
    let shape_type = ShapeType::from_id((flags >> 4) & 7)
        .ok_or_else(|| bad(format!("bad shape type in flags {flags}")))?;
    let diameter = val(r)?;
    let position = [val(r)?, val(r)?];
    let angle = val(r)?;
    let n_shapes = r.u8()? as usize;
    if n_shapes == 0 {
        return Err(bad("body without shapes"));
    }
    let mut shapes = Vec::with_capacity(n_shapes);
    for _ in 0..n_shapes {
        let shape = match r.u8()? {
            0 => {
                let radius = val(r)?;
                if radius.is_nan() || radius <= 0.0 {
                    return Err(bad(format!("circle radius {radius} must be > 0")));
                }
                Shape::Circle { radius }
            }
            1 => {
                let (a, b) = (val(r)?, val(r)?);
                Shape::Polygon {
                    vertices: vec![[a, b], [-a, b], [-a, -b], [a, -b]],
                }
            }
            2 => {
                let n = r.u8()? as usize;
                let mut vertices = Vec::with_capacity(n);
                for _ in 0..n {
                    vertices.push([val(r)?, val(r)?]);
                }
                Shape::Polygon { vertices }
            }
            k => return Err(bad(format!("unknown shape kind {k}"))),
        };
        if let Shape::Polygon { vertices } = &shape {
            check_convex_ccw(vertices)?;
        }
        shapes.push(shape);
    }
    let body = Body {
        dynamic: flags & 1 == 1,
        color,
        shape_type,
        diameter,
        position,
        angle,
        shapes,
        is_wall,
    };
    let finite = body.diameter.is_finite()
        && body.position.iter().all(|v| v.is_finite())
        && body.angle.is_finite()
        && body.shapes.iter().all(|s| match s {
            Shape::Circle { radius } => radius.is_finite(),
            Shape::Polygon { vertices } => vertices.iter().flatten().all(|v| v.is_finite()),
        });
    if !finite {
        return Err(bad("non-finite body value"));
    }
    Ok(body)
}

fn check_convex_ccw(v: &[[f64; 2]]) -> Result<(), SimError> {
    let n = v.len();
    if !(3..=8).contains(&n) {
        return Err(bad(format!("polygon with {n} vertices (3..=8 supported)")));
    }
    for i in 0..n {
        let (p0, p1, p2) = (v[i], v[(i + 1) % n], v[(i + 2) % n]);
        let cross = (p1[0] - p0[0]) * (p2[1] - p1[1]) - (p1[1] - p0[1]) * (p2[0] - p1[0]);
        if cross.is_nan() || cross <= 0.0 {
            return Err(bad("polygon is not strictly convex counter-clockwise"));
        }
    }
    Ok(())
}

/// Decode a task file in the `tasks.bin` format. Pure; errors are
/// [`SimError::BadTaskFile`].
pub fn parse_tasks(bytes: &[u8]) -> Result<TaskSet, SimError> {
    let mut r = Reader(crate::bytes::Reader::new(bytes));
    if r.take(8)? != b"PHYRTSK1" {
        return Err(bad("missing PHYRTSK1 magic"));
    }
    let n_values = r.u32()? as usize;
    let raw = r.take(
        n_values
            .checked_mul(8)
            .ok_or_else(|| bad("value count overflow"))?,
    )?;
    let values: Vec<f64> = raw
        .chunks_exact(8)
        .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]))
        .collect();
    let n_walls = r.u8()? as usize;
    let mut walls = Vec::with_capacity(n_walls);
    for _ in 0..n_walls {
        walls.push(read_body(&mut r, &values, true)?);
    }
    let n_templates = r.u8()? as usize;
    let mut templates = Vec::with_capacity(n_templates);
    for _ in 0..n_templates {
        let n = r.u8()? as usize;
        let id = r.str(n)?;
        let n = r.u16()? as usize;
        let description = r.str(n)?;
        templates.push(Template { id, description });
    }
    let n_tasks = r.u16()? as usize;
    let mut tasks = Vec::with_capacity(n_tasks);
    let mut index = HashMap::with_capacity(n_tasks);
    for _ in 0..n_tasks {
        let ti = r.u8()? as usize;
        let template = templates
            .get(ti)
            .ok_or_else(|| bad(format!("template index {ti} out of range")))?;
        let instance = r.u16()?;
        let position_in_template = r.u8()?;
        let flags = r.u8()?;
        let body1 = r.u8()? as usize;
        let body2 = r.u8()? as usize;
        let relation = r.u8()?;
        let n_bodies = r.u8()? as usize;
        let mut bodies = walls.clone();
        for _ in 0..n_bodies {
            bodies.push(read_body(&mut r, &values, false)?);
        }
        let task_id = format!("{}:{:03}", template.id, instance);
        if body1 >= bodies.len() || body2 >= bodies.len() || body1 == body2 {
            return Err(bad(format!(
                "task {task_id}: goal bodies {body1},{body2} out of range"
            )));
        }
        if relation != RELATION_TOUCHING {
            return Err(bad(format!(
                "task {task_id}: relation {relation} unsupported (TOUCHING only)"
            )));
        }
        if index.insert(task_id.clone(), tasks.len()).is_some() {
            return Err(bad(format!("duplicate task id {task_id}")));
        }
        tasks.push(PhyreTask {
            task_id,
            template_id: template.id.clone(),
            instance,
            position_in_template,
            description: template.description.clone(),
            goal: Goal {
                body1,
                body2,
                relation,
            },
            has_solutions: flags & 1 == 1,
            bodies,
        });
    }
    if r.0.pos() != bytes.len() {
        return Err(bad(format!("{} trailing bytes", bytes.len() - r.0.pos())));
    }
    Ok(TaskSet {
        tasks,
        templates,
        index,
    })
}

/// The first 10 000 actions of PHYRE's default ball action set (seed 42), bit-exact f32.
pub fn default_actions() -> &'static [Action] {
    static ACTS: OnceLock<Vec<Action>> = OnceLock::new();
    ACTS.get_or_init(|| {
        ACTIONS_10K_BIN
            .chunks_exact(12)
            .map(|c| {
                let f = |o: usize| f32::from_le_bytes([c[o], c[o + 1], c[o + 2], c[o + 3]]);
                Action {
                    x: f(0),
                    y: f(4),
                    r: f(8),
                }
            })
            .collect()
    })
}
