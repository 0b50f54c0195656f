//! The sim source's renderer: the 1024x768 mono8 image the on-board camera sees (DESIGN
//! section 5), through the *true* intrinsics and `E_T_C` of the scenario and the LWR IV's FK.
//!
//! One frame is drawn row by row into the caller's buffer (in place, in shared memory):
//! 1. the flank plane `y = flank.distance_m`, met per pixel by the pixel ray (the ray
//!    direction moves linearly along a row, so each pixel costs one division), textured by a
//!    periodic brushed-metal table fixed to the plane;
//! 2. per hole, inside the image span that can show it: the dark disc of `hole_diameter_m`,
//!    anti-aliased from the exact ray-plane hit, so oblique views give true ellipses;
//! 3. per inserted or tightened screw: its shaft and the bright, centre-shaded tip disc of
//!    `screw_diameter_m`, `screw_protrusion_m` out of the flank towards the robot;
//! 4. the tool body (a 14 mm cylinder from the flange to `E_T_tool`, paper section III) where
//!    it lies in front of the flank;
//! 5. lighting (gain, a gradient across the image, a slow flicker) and sensor noise, read
//!    from a seeded unit-noise table at offsets drawn per frame from `(seed, time)`.
//!
//! The frame is a pure function of (scenario, truth, q, time): the same inputs give the same
//! bytes. Nothing is allocated per frame.

mod geometry;
mod tables;

pub use geometry::{project, Span, ToolCylinder, ToolHit, NEAR_M};
pub use tables::{TEXEL_M, TEXTURE_SIZE};

use geometry::{circle_hull, perpendiculars, span_of, Outline};
use nalgebra::{Point3, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared_types::config::{CameraConfig, CheckConfig, ConfigError, PoseConfig};
use shared_types::robot::{JointVector, Lwr4, Pose};
use shared_types::samples::{
    HoleState, WorldTruth, IMAGE_BYTES, IMAGE_HEIGHT, IMAGE_WIDTH, MAX_HOLES,
};
use shared_types::scenario::{FlankSection, LightingSection, Scenario};
use shared_types::validate::{check_range, SampleError, Validate};

/// Diameter of the screwing tool [m] (paper, section III: "the tool is 14 mm wide").
pub const TOOL_DIAMETER_M: f64 = 0.014;
/// Grey level of a hole's inside, before lighting.
pub const HOLE_GREY: f32 = 18.0;
/// Grey level where a pixel ray misses the flank, before lighting.
pub const BACKGROUND_GREY: f32 = 40.0;
/// Grey level at the centre of a screw tip (polished, facing the camera), before lighting.
pub const TIP_CENTRE_GREY: f32 = 245.0;
/// Fraction of the tip's brightness lost at its rim.
const TIP_FALLOFF: f32 = 0.4;
/// Shaft grey at grazing view and its gain at frontal view, before lighting.
const SHAFT_GREY: (f32, f32) = (60.0, 100.0);
/// Tool grey at grazing view and its gain at frontal view (dark anodised), before lighting.
const TOOL_GREY: (f32, f32) = (30.0, 55.0);
/// Direction of the lighting gradient across the image (30 deg below the u axis).
const GRADIENT_DIRECTION: (f32, f32) = (0.866_025_4, 0.5);
/// Frequencies [Hz] and weights of the flicker's two slow waves.
const FLICKER_WAVES: [(f64, f64); 2] = [(0.5, 0.7), (1.7, 0.3)];
/// Tolerance on a truth hole's distance from the scenario's flank plane [m].
const HOLE_ON_FLANK_TOLERANCE_M: f64 = 1e-3;

/// What the renderer needs to know about the world that does not change during a run.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderSetup {
    /// True intrinsics (`truth.camera` of the scenario).
    pub camera: CameraConfig,
    /// True `E_T_C` (`truth.camera_in_flange`).
    pub camera_in_flange: PoseConfig,
    /// `E_T_tool` of the cell config (the tool is not miscalibrated in the sim).
    pub tool_in_flange: PoseConfig,
    /// The true flank and its grid.
    pub flank: FlankSection,
    /// Illumination.
    pub lighting: LightingSection,
    /// Sensor noise [grey levels, standard deviation].
    pub camera_sigma: f64,
    /// Seed of the texture and of every frame's noise.
    pub seed: u64,
}

impl RenderSetup {
    /// The setup of a scenario, with the tool of the cell config.
    pub fn from_scenario(scenario: &Scenario, tool_in_flange: &PoseConfig) -> RenderSetup {
        RenderSetup {
            camera: scenario.truth.camera,
            camera_in_flange: scenario.truth.camera_in_flange,
            tool_in_flange: *tool_in_flange,
            flank: scenario.flank,
            lighting: scenario.lighting,
            camera_sigma: scenario.noise.camera_sigma,
            seed: scenario.scenario.seed,
        }
    }
}

impl CheckConfig for RenderSetup {
    fn check(&self, _key: &str) -> Result<(), ConfigError> {
        self.camera.check("truth.camera")?;
        self.camera_in_flange.check("truth.camera_in_flange")?;
        self.tool_in_flange.check("calibration.tool_in_flange")?;
        self.flank.check("flank")?;
        let n = shared_types::config::check_number;
        n("noise.camera_sigma", self.camera_sigma, 0.0, 64.0)?;
        n("lighting.gain", self.lighting.gain, 0.05, 4.0)?;
        n("lighting.gradient", self.lighting.gradient, 0.0, 0.9)?;
        n("lighting.flicker", self.lighting.flicker, 0.0, 0.5)
    }
}

/// Why a frame could not be rendered.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum RenderError {
    /// The pixel buffer is not one 1024x768 mono8 frame.
    #[error("pixel buffer holds {len} bytes, a 1024x768 mono8 frame needs {IMAGE_BYTES}")]
    PixelBuffer {
        /// Its length.
        len: usize,
    },
    /// The world truth failed validation.
    #[error("world/truth is invalid: {0}")]
    Truth(SampleError),
    /// The joint positions are not finite or not plausible.
    #[error("q: {0}")]
    Joints(SampleError),
    /// A truth hole does not lie on the scenario's flank plane.
    #[error("truth hole {id} lies at y = {y} m, off the flank plane y = {flank_y} m")]
    HoleOffFlank {
        /// Hole id.
        id: u32,
        /// Its base y [m].
        y: f64,
        /// The flank's y [m].
        flank_y: f64,
    },
}

/// One hole of the prepared frame: plane coordinates and the spans that can show it.
#[derive(Debug, Clone, Copy, Default)]
struct HoleFeature {
    x: f32,
    z: f32,
    hole: Option<Span>,
    screw: Option<Span>,
}

/// Everything the pixel loop needs for one frame, in f32.
#[derive(Debug, Clone, Copy, Default)]
struct Frame {
    /// Columns of `B_R_C` divided by the focal lengths, and the ray of pixel (0, 0) [B].
    du: [f32; 3],
    dv: [f32; 3],
    d00: [f32; 3],
    /// Camera centre in B [m].
    centre: [f32; 3],
    /// Signed distances along base Y from the camera to the flank and to the tip plane [m].
    to_flank: f32,
    to_tips: f32,
    holes: [HoleFeature; MAX_HOLES],
    hole_count: usize,
    tool: ToolCylinder,
    tool_span: Option<Span>,
    tool_outline: Option<Outline>,
    gain: f32,
    noise_offsets_seed: u64,
}

/// Renders the on-board camera's view of the simulated flank (see the module docs).
#[derive(Debug, Clone)]
pub struct SimRenderer {
    setup: RenderSetup,
    robot: Lwr4,
    texture: Vec<u8>,
    noise: Vec<i8>,
    noise_scale: f32,
    flicker_phase: [f64; 2],
    footprint_scale: f32,
    /// Scratch rows of the two drawing threads.
    rows: [Vec<f32>; 2],
    two_threads: bool,
    light_col: Vec<f32>,
    frame: Frame,
}

impl SimRenderer {
    /// Builds the texture and noise tables (a few tens of ms) after checking the setup.
    pub fn new(setup: RenderSetup) -> Result<SimRenderer, ConfigError> {
        setup.check("")?;
        let mut rng = ChaCha8Rng::seed_from_u64(setup.seed ^ 0xF11C_4E00_0000_0003);
        let flicker_phase = [
            rng.random_range(0.0..core::f64::consts::TAU),
            rng.random_range(0.0..core::f64::consts::TAU),
        ];
        let robot = Lwr4 {
            e_t_c: setup.camera_in_flange.to_pose(),
            e_t_tool: setup.tool_in_flange.to_pose(),
            ..Lwr4::default()
        };
        Ok(SimRenderer {
            texture: tables::flank_texture(setup.seed),
            noise: tables::noise_table(setup.seed),
            noise_scale: setup.camera_sigma as f32 / tables::NOISE_UNITS_PER_SIGMA,
            flicker_phase,
            footprint_scale: (1.0 / (setup.camera.fx * setup.camera.fy).sqrt()) as f32,
            rows: [vec![0.0; IMAGE_WIDTH], vec![0.0; IMAGE_WIDTH]],
            two_threads: false,
            light_col: vec![0.0; IMAGE_WIDTH],
            frame: Frame::default(),
            robot,
            setup,
        })
    }

    /// The setup it renders.
    pub fn setup(&self) -> &RenderSetup {
        &self.setup
    }

    /// The true camera pose `B_T_C` at `q`.
    pub fn camera_pose(&self, q: &[f64; 7]) -> Pose {
        self.robot.camera_pose(&JointVector::from(*q))
    }

    /// Renders the frame seen at `q` [rad] at `time_ns` into `pixels` (row-major mono8).
    pub fn render(
        &mut self,
        truth: &WorldTruth,
        q: &[f64; 7],
        time_ns: u64,
        pixels: &mut [u8],
    ) -> Result<(), RenderError> {
        let len = pixels.len();
        let pixels: &mut [u8; IMAGE_BYTES] = pixels
            .try_into()
            .map_err(|_| RenderError::PixelBuffer { len })?;
        self.prepare(truth, q, time_ns)?;
        self.draw(pixels);
        Ok(())
    }

    /// Checks the inputs and sets up the frame for [`SimRenderer::draw`]: camera pose,
    /// feature spans, lighting and the noise draw. Everything that can fail happens here.
    pub fn prepare(
        &mut self,
        truth: &WorldTruth,
        q: &[f64; 7],
        time_ns: u64,
    ) -> Result<(), RenderError> {
        check_range("q", q, -core::f64::consts::PI, core::f64::consts::PI)
            .map_err(RenderError::Joints)?;
        let b_t_e = self.robot.flange_pose(&JointVector::from(*q));
        self.prepare_at_flange(truth, &b_t_e, time_ns)
    }

    /// As [`SimRenderer::prepare`], from the flange pose `B_T_E` instead of q (for views
    /// chosen in Cartesian space, e.g. in tests and tools).
    pub fn prepare_at_flange(
        &mut self,
        truth: &WorldTruth,
        b_t_e: &Pose,
        time_ns: u64,
    ) -> Result<(), RenderError> {
        truth.validate().map_err(RenderError::Truth)?;
        let flank = &self.setup.flank;
        for h in &truth.holes[..truth.hole_count as usize] {
            if (h.position[1] - flank.distance_m).abs() > HOLE_ON_FLANK_TOLERANCE_M {
                return Err(RenderError::HoleOffFlank {
                    id: h.id,
                    y: h.position[1],
                    flank_y: flank.distance_m,
                });
            }
        }
        let b_t_c = b_t_e * self.robot.e_t_c;
        self.frame = self.frame_at(&b_t_c, b_t_e, truth, time_ns);
        Ok(())
    }

    fn frame_at(&self, b_t_c: &Pose, b_t_e: &Pose, truth: &WorldTruth, time_ns: u64) -> Frame {
        let k = &self.setup.camera;
        let r = b_t_c.rotation.matrix();
        let c = b_t_c.translation.vector;
        let col = |j: usize, s: f64| {
            [
                (r[(0, j)] * s) as f32,
                (r[(1, j)] * s) as f32,
                (r[(2, j)] * s) as f32,
            ]
        };
        let d00 = r * Vector3::new(-k.cx / k.fx, -k.cy / k.fy, 1.0);
        let flank = &self.setup.flank;
        let tips_y = flank.screw_tip(0)[1];
        let mut frame = Frame {
            du: col(0, 1.0 / k.fx),
            dv: col(1, 1.0 / k.fy),
            d00: [d00.x as f32, d00.y as f32, d00.z as f32],
            centre: [c.x as f32, c.y as f32, c.z as f32],
            to_flank: (flank.distance_m - c.y) as f32,
            to_tips: (tips_y - c.y) as f32,
            hole_count: truth.hole_count as usize,
            gain: self.gain_at(time_ns),
            noise_offsets_seed: splitmix(self.setup.seed ^ splitmix(time_ns)),
            ..Frame::default()
        };
        let c_t_b = b_t_c.inverse();
        let (ex, ez) = (Vector3::x(), Vector3::z());
        let in_camera = |p: Point3<f64>| c_t_b * p;
        for (f, h) in frame
            .holes
            .iter_mut()
            .zip(&truth.holes[..truth.hole_count as usize])
        {
            let centre = Point3::new(h.position[0], flank.distance_m, h.position[2]);
            let tip = Point3::new(h.position[0], tips_y, h.position[2]);
            f.x = centre.x as f32;
            f.z = centre.z as f32;
            let hole_r = flank.hole_diameter_m / 2.0;
            f.hole = span_of(k, circle_hull(centre, ex, ez, hole_r).map(in_camera));
            let screwed = matches!(
                HoleState::from_wire(h.state),
                Some(HoleState::Inserted | HoleState::Tightened)
            );
            let screw_r = flank.screw_diameter_m / 2.0;
            f.screw = screwed
                .then(|| {
                    let ends = circle_hull(centre, ex, ez, screw_r)
                        .chain(circle_hull(tip, ex, ez, screw_r));
                    span_of(k, ends.map(in_camera))
                })
                .flatten();
        }
        (frame.tool, frame.tool_span, frame.tool_outline) = self.tool_in_camera(&c_t_b, b_t_e);
        frame
    }

    /// The tool cylinder in frame C, the image span that can show it, and its outline.
    fn tool_in_camera(
        &self,
        c_t_b: &Pose,
        b_t_e: &Pose,
    ) -> (ToolCylinder, Option<Span>, Option<Outline>) {
        let e_t_tool = &self.robot.e_t_tool;
        let axis_e = e_t_tool.rotation.matrix().column(2).into_owned();
        let tip_e = e_t_tool.translation.vector;
        // Back from the tip along the axis to the flange plane z_E = 0.
        let length = if axis_e.z > 0.1 {
            tip_e.z / axis_e.z
        } else {
            tip_e.norm()
        };
        let c_t_e = c_t_b * b_t_e;
        let tip = c_t_e * Point3::from(tip_e);
        let axis = c_t_e.rotation * axis_e;
        let radius = TOOL_DIAMETER_M / 2.0;
        let tool = ToolCylinder {
            tip: [tip.x as f32, tip.y as f32, tip.z as f32],
            axis: [axis.x as f32, axis.y as f32, axis.z as f32],
            length: length as f32,
            radius: radius as f32,
        };
        // Only the part at least a radius in front of the camera plane can be projected; what
        // is closer lies inside the lens housing's blind zone.
        let back = tip - axis * length;
        let z_min = NEAR_M + radius;
        let clip = |from: Point3<f64>, to: Point3<f64>| {
            if from.z >= z_min {
                from
            } else {
                from + (to - from) * ((z_min - from.z) / (to.z - from.z))
            }
        };
        if tip.z < z_min && back.z < z_min {
            return (tool, None, None);
        }
        let (a, b) = (clip(tip, back), clip(back, tip));
        let (e1, e2) = perpendiculars(&axis);
        let hull = || circle_hull(a, e1, e2, radius).chain(circle_hull(b, e1, e2, radius));
        let span = span_of(&self.setup.camera, hull());
        (tool, span, Outline::of(&self.setup.camera, hull()))
    }

    /// Overall brightness at `time_ns`: gain times the slow flicker.
    fn gain_at(&self, time_ns: u64) -> f32 {
        let t = (time_ns % 3_600_000_000_000) as f64 * 1e-9;
        let wave: f64 = FLICKER_WAVES
            .iter()
            .zip(self.flicker_phase)
            .map(|(&(hz, w), phase)| w * (core::f64::consts::TAU * hz * t + phase).sin())
            .sum();
        (self.setup.lighting.gain * (1.0 + self.setup.lighting.flicker * wave)) as f32
    }

    /// Draws the frame set up by the last successful [`SimRenderer::prepare`].
    pub fn draw(&mut self, pixels: &mut [u8; IMAGE_BYTES]) {
        let f = self.frame;
        let g = self.setup.lighting.gradient as f32;
        for (u, l) in self.light_col.iter_mut().enumerate() {
            *l = f.gain * g * GRADIENT_DIRECTION.0 * (u as f32 / (IMAGE_WIDTH - 1) as f32 - 0.5);
        }
        // The noise offsets are drawn in row order first, so the image does not depend on how
        // the rows are shared out.
        let mut rng = ChaCha8Rng::seed_from_u64(f.noise_offsets_seed);
        let mut offsets = [0usize; IMAGE_HEIGHT];
        for o in offsets.iter_mut() {
            *o = rng.random_range(0..tables::NOISE_LEN);
        }
        let mut rows = std::mem::take(&mut self.rows);
        let [upper_row, lower_row] = &mut rows;
        let this = &*self;
        if self.two_threads {
            // Two bands of rows on two threads: on simulated time the whole cell waits for
            // this frame, and the other core is free.
            let (upper, lower) = pixels.split_at_mut(IMAGE_BYTES / 2);
            std::thread::scope(|scope| {
                scope.spawn(|| this.draw_band(&f, 0, upper, upper_row, &offsets));
                this.draw_band(&f, IMAGE_HEIGHT / 2, lower, lower_row, &offsets);
            });
        } else {
            this.draw_band(&f, 0, pixels, upper_row, &offsets);
        }
        self.rows = rows;
    }

    /// Draws on two threads (simulated time, where the cell waits for the frame) or on one
    /// (real time, where the other core belongs to the 1 kHz loops).
    pub fn with_two_threads(mut self, two: bool) -> SimRenderer {
        self.two_threads = two;
        self
    }

    /// Draws the rows from `first` on into `out` (whole rows), with `row` as scratch.
    fn draw_band(
        &self,
        f: &Frame,
        first: usize,
        out: &mut [u8],
        row: &mut [f32],
        offsets: &[usize; IMAGE_HEIGHT],
    ) {
        let g = self.setup.lighting.gradient as f32;
        for (i, out) in out.chunks_exact_mut(IMAGE_WIDTH).enumerate() {
            let v = first + i;
            let d0 = add(f.d00, scale(f.dv, v as f32));
            self.flank_row(row, f, d0);
            for h in &f.holes[..f.hole_count] {
                if let Some(s) = h.hole.filter(|s| s.has_row(v)) {
                    self.hole_row(row, f, d0, h, s);
                }
                if let Some(s) = h.screw.filter(|s| s.has_row(v)) {
                    self.screw_row(row, f, d0, h, s);
                }
            }
            if let Some(s) = f.tool_span.filter(|s| s.has_row(v)) {
                self.tool_row(row, f, v, s);
            }
            let light_row = f.gain
                * (1.0 + g * GRADIENT_DIRECTION.1 * (v as f32 / (IMAGE_HEIGHT - 1) as f32 - 0.5));
            self.finish_row(row, light_row, offsets[v], out);
        }
    }

    /// Step 1: the textured flank (or the background where the ray misses it). The texture
    /// coordinates are exact every [`SUBSPAN`] pixels and linear in between (the perspective
    /// error over 16 px is far below a texel); the features are drawn from exact hits.
    fn flank_row(&self, row: &mut [f32], f: &Frame, d0: [f32; 3]) {
        let inv_texel = (1.0 / TEXEL_M) as f32;
        let texel_at = |u: usize| -> Option<[f32; 2]> {
            let d = add(d0, scale(f.du, u as f32));
            let t = f.to_flank / d[1];
            (t > 0.0).then(|| {
                [
                    (f.centre[0] + t * d[0]) * inv_texel,
                    (f.centre[2] + t * d[2]) * inv_texel,
                ]
            })
        };
        let mut left = texel_at(0);
        for (i, chunk) in row.chunks_exact_mut(SUBSPAN).enumerate() {
            let right = texel_at((i + 1) * SUBSPAN);
            match (left, right) {
                (Some(a), Some(b)) => {
                    // 16.16 fixed point: no float-to-int conversion per pixel.
                    let fixed = |v: f32| (v as f64 * 65536.0) as i64;
                    let (mut x, mut z) = (fixed(a[0]), fixed(a[1]));
                    let step_x = (fixed(b[0]) - x) / SUBSPAN as i64;
                    let step_z = (fixed(b[1]) - z) / SUBSPAN as i64;
                    for out in chunk.iter_mut() {
                        *out = bilinear_fixed(&self.texture, x, z);
                        x += step_x;
                        z += step_z;
                    }
                }
                _ => {
                    for (j, out) in chunk.iter_mut().enumerate() {
                        *out = match texel_at(i * SUBSPAN + j) {
                            Some([x, z]) => bilinear(&self.texture, x, z),
                            None => BACKGROUND_GREY,
                        };
                    }
                }
            }
            left = right;
        }
    }

    /// Step 2: a dark hole, anti-aliased over the pixel's footprint on the plane.
    fn hole_row(&self, row: &mut [f32], f: &Frame, d0: [f32; 3], h: &HoleFeature, s: Span) {
        let r = (self.setup.flank.hole_diameter_m / 2.0) as f32;
        for (u, p) in row.iter_mut().enumerate().take(s.u1).skip(s.u0) {
            let d = add(d0, scale(f.du, u as f32));
            let t = f.to_flank / d[1];
            if t.is_nan() || t <= 0.0 {
                continue;
            }
            let (dx, dz) = (f.centre[0] + t * d[0] - h.x, f.centre[2] + t * d[2] - h.z);
            let footprint = t * self.footprint_scale / d[1].abs().sqrt();
            let cover = coverage((dx * dx + dz * dz).sqrt() - r, footprint);
            if cover > 0.0 {
                *p += (HOLE_GREY - *p) * cover;
            }
        }
    }

    /// Step 3: the screw's shaft, then its tip disc, brighter at the centre.
    fn screw_row(&self, row: &mut [f32], f: &Frame, d0: [f32; 3], h: &HoleFeature, s: Span) {
        let r = (self.setup.flank.screw_diameter_m / 2.0) as f32;
        for (u, p) in row.iter_mut().enumerate().take(s.u1).skip(s.u0) {
            let d = add(d0, scale(f.du, u as f32));
            let (t_flank, t_tip) = (f.to_flank / d[1], f.to_tips / d[1]);
            if t_tip.is_nan() || t_tip <= 0.0 {
                continue;
            }
            let footprint = t_tip * self.footprint_scale / d[1].abs().sqrt();
            // The ray between the tip plane and the flank, in plane coordinates around the axis.
            let a = [
                f.centre[0] + t_tip * d[0] - h.x,
                f.centre[2] + t_tip * d[2] - h.z,
            ];
            let w = [(t_flank - t_tip) * d[0], (t_flank - t_tip) * d[2]];
            let (ww, aw, aa) = (
                w[0] * w[0] + w[1] * w[1],
                a[0] * w[0] + a[1] * w[1],
                a[0] * a[0] + a[1] * a[1],
            );
            let closest = if ww > 0.0 {
                (-aw / ww).clamp(0.0, 1.0)
            } else {
                0.0
            };
            let (mx, mz) = (a[0] + closest * w[0], a[1] + closest * w[1]);
            let shaft_cover = coverage((mx * mx + mz * mz).sqrt() - r, footprint);
            if shaft_cover > 0.0 {
                let disc = aw * aw - ww * (aa - r * r);
                let facing = if disc > 0.0 && ww > 0.0 {
                    let s_in = ((-aw - disc.sqrt()) / ww).max(0.0);
                    let n = [(a[0] + s_in * w[0]) / r, (a[1] + s_in * w[1]) / r];
                    ((n[0] * d[0] + n[1] * d[2]) / norm(d)).abs().min(1.0)
                } else {
                    0.0
                };
                *p += (SHAFT_GREY.0 + SHAFT_GREY.1 * facing - *p) * shaft_cover;
            }
            let rho = aa.sqrt();
            let tip_cover = coverage(rho - r, footprint);
            if tip_cover > 0.0 {
                let rel = (rho / r).min(1.0);
                let grey = TIP_CENTRE_GREY * (1.0 - TIP_FALLOFF * rel * rel);
                *p += (grey - *p) * tip_cover;
            }
        }
    }

    /// Step 4: the tool, where it lies in front of the flank.
    fn tool_row(&self, row: &mut [f32], f: &Frame, v: usize, s: Span) {
        let k = &self.setup.camera;
        let yn = ((v as f64 - k.cy) / k.fy) as f32;
        let (fx, cx) = (k.fx as f32, k.cx as f32);
        let (u0, u1) = match f.tool_outline {
            Some(outline) => match outline.columns(v) {
                Some((u0, u1)) => (u0.max(s.u0), u1.min(s.u1)),
                None => return,
            },
            None => (s.u0, s.u1),
        };
        for (u, p) in row.iter_mut().enumerate().take(u1).skip(u0) {
            let d_c = [(u as f32 - cx) / fx, yn, 1.0];
            let Some(hit) = f.tool.hit(d_c) else { continue };
            let d_b = add(add(f.d00, scale(f.dv, v as f32)), scale(f.du, u as f32));
            let t_flank = f.to_flank / d_b[1];
            if t_flank > 0.0 && t_flank < hit.depth {
                continue;
            }
            *p = TOOL_GREY.0 + TOOL_GREY.1 * hit.facing;
        }
    }

    /// Step 5: lighting and sensor noise, then quantisation into the output row.
    fn finish_row(&self, row: &[f32], light_row: f32, offset: usize, out: &mut [u8]) {
        let noise = &self.noise[offset..offset + IMAGE_WIDTH];
        let k = self.noise_scale;
        for (((o, &grey), &lc), &n) in out.iter_mut().zip(row).zip(&self.light_col).zip(noise) {
            let v = grey * (light_row + lc) + n as f32 * k;
            *o = (v + 0.5).clamp(0.0, 255.0) as u8;
        }
    }
}

/// Pixels between exact texture coordinates in [`SimRenderer::flank_row`].
const SUBSPAN: usize = 16;
const _: () = assert!(IMAGE_WIDTH.is_multiple_of(SUBSPAN));

/// The texture at texel coordinates (x, z), bilinear, wrapping.
#[inline(always)]
fn bilinear(tex: &[u8], x: f32, z: f32) -> f32 {
    let mask = TEXTURE_SIZE - 1;
    let (x0, z0) = (floor_i32(x), floor_i32(z));
    let (fx, fz) = (x - x0 as f32, z - z0 as f32);
    let (ix, iz) = ((x0 as usize) & mask, (z0 as usize) & mask);
    let (ix1, row0, row1) = (
        (ix + 1) & mask,
        iz * TEXTURE_SIZE,
        ((iz + 1) & mask) * TEXTURE_SIZE,
    );
    let at = |i: usize| tex[i] as f32;
    let top = at(row0 + ix) + (at(row0 + ix1) - at(row0 + ix)) * fx;
    let bottom = at(row1 + ix) + (at(row1 + ix1) - at(row1 + ix)) * fx;
    top + (bottom - top) * fz
}

/// The texture at 16.16 fixed-point texel coordinates, bilinear with 8-bit weights, wrapping.
#[inline(always)]
fn bilinear_fixed(tex: &[u8], x: i64, z: i64) -> f32 {
    let mask = (TEXTURE_SIZE - 1) as i64;
    let (ix, iz) = (((x >> 16) & mask) as usize, ((z >> 16) & mask) as usize);
    let (fx, fz) = (((x >> 8) & 0xFF) as i32, ((z >> 8) & 0xFF) as i32);
    let ix1 = (ix + 1) & mask as usize;
    let (row0, row1) = (iz * TEXTURE_SIZE, ((iz + 1) & mask as usize) * TEXTURE_SIZE);
    let at = |i: usize| tex[i] as i32;
    let top = at(row0 + ix) * (256 - fx) + at(row0 + ix1) * fx;
    let bottom = at(row1 + ix) * (256 - fx) + at(row1 + ix1) * fx;
    (top * (256 - fz) + bottom * fz) as f32 * (1.0 / 65536.0)
}

/// `floor` without a libm call (x86-64 without SSE4.1 has no floor instruction).
#[inline(always)]
fn floor_i32(x: f32) -> i32 {
    // Saturates for texels near the horizon, where `as` clamps to i32::MIN.
    let i = x as i32;
    i.saturating_sub((x < i as f32) as i32)
}

/// Fraction of a pixel of linear size `footprint` inside an edge at signed distance `dist`
/// (negative inside), for a straight edge across a square box filter.
fn coverage(dist: f32, footprint: f32) -> f32 {
    (0.5 - dist / footprint).clamp(0.0, 1.0)
}

fn add(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] + b[0], a[1] + b[1], a[2] + b[2]]
}

fn scale(a: [f32; 3], s: f32) -> [f32; 3] {
    [a[0] * s, a[1] * s, a[2] * s]
}

fn norm(a: [f32; 3]) -> f32 {
    (a[0] * a[0] + a[1] * a[1] + a[2] * a[2]).sqrt()
}

/// SplitMix64: a cheap, well-mixed hash of a 64-bit value (per-frame noise seeds).
fn splitmix(x: u64) -> u64 {
    let mut z = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests;
