"""Request and response bodies of the v1 HTTP contract (docs/api.md; names fixed).

Units: SI; pressures in kPa; angles in radians. Every Cartesian quantity is in the request's
``frame``: ``robot`` (x forward, y left, z up) or ``unity`` (x right, y up, z forward).
Requests are strict: numbers must be JSON numbers (no booleans, no strings), finite, and
arrays have exact lengths; unknown fields are refused.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator

Finite = Annotated[float, Field(allow_inf_nan=False)]
PositiveFinite = Annotated[float, Field(gt=0, allow_inf_nan=False)]
Vec3 = Annotated[list[Finite], Field(min_length=3, max_length=3)]
Vec4 = Annotated[list[Finite], Field(min_length=4, max_length=4)]
Mat3 = Annotated[list[Vec3], Field(min_length=3, max_length=3)]
ArmName = Literal["right", "left"]
FrameName = Literal["robot", "unity"]
Objective = Literal["min_pressure", "smooth"]
Status = Literal[
    "ok",
    "saturated_low",
    "saturated_high",
    "infeasible",
    "approximate",
    "unstable",
    "timed_out",
    "rate_limited",
]
StiffnessModelName = Literal["full", "joints"]
AlongName = Literal["force", "motion"]
_MODEL_DOC = (
    "full (default): muscles + gravity + hand load, the stiffness the hand feels; "
    "joints: the paper's joints-only chain"
)
_ALONG_DOC = (
    "force (default): 1/(c^T Bc c), met by a force-controlled push along c; "
    "motion: c^T Kc c, met when the hand is moved along c"
)


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)


class _Response(BaseModel):
    model_config = ConfigDict(extra="forbid")


_WEARER_DOC = (
    "the wearer's arm in the model: a profile name of the parameter file (see /v1/model "
    "wearer.profiles; 'none' is the empty exo) or a wearer; default: the parameter file's "
    "wearer.default (the packaged one is 'none'). With a wearer, gravity torques and gravity's "
    "stiffness hold support of its arm's weight; the arm's inertia is the whole arm"
)


class Wearer(_Request):
    """A wearer: the fields given here over those of ``profile`` (every field is needed when
    no profile is named)."""

    profile: str | None = Field(None, description="profile whose values the fields given here replace")
    sex: Literal["male", "female"] | None = Field(None, description="which row of de Leva's table")
    body_mass: Annotated[float, Field(gt=0, le=300, allow_inf_nan=False)] | None = Field(
        None, description="body mass [kg]"
    )
    height: Annotated[float, Field(gt=0, le=2.5, allow_inf_nan=False)] | None = Field(
        None, description="standing height [m]"
    )
    support: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] | None = Field(
        None,
        description="share of the arm's weight the device carries, in [0, 1] (1: relaxed arm; 0: "
        "the user holds their own arm, as the empty exo)",
    )
    cuff_upper_arm: PositiveFinite | None = Field(
        None, description="upper-arm cuff, from the shoulder joint centre along the link [m]"
    )
    cuff_forearm: PositiveFinite | None = Field(
        None, description="forearm cuff, from the elbow joint centre along the link [m]"
    )
    com_reference: Literal["wearer", "link"] | None = Field(
        None,
        description="centres of mass by the wearer's own segment lengths (wearer) or by the exo's "
        "link lengths (link)",
    )


WearerChoice = Annotated[str | Wearer, Field(description=_WEARER_DOC)]


class PoseRequest(_Request):
    arm: ArmName = Field("right", description="which arm")
    frame: FrameName = Field("robot", description="frame of every Cartesian input and output")
    q: Vec4 = Field(description="joint angles J1..J4 [rad]")
    wearer: WearerChoice | None = None


class KinematicsRequest(PoseRequest):
    """Hand position, Jacobian and gravity torques at q (within the URDF joint limits)."""


class StiffnessRequest(PoseRequest):
    """The forward model at given pressures (q within the actuation ranges)."""

    pressure_a: Vec4 = Field(description="pressures of bundles a [kPa], within the supply range")
    pressure_b: Vec4 = Field(description="pressures of bundles b [kPa], within the supply range")
    hand_force: Vec3 | None = Field(
        None, description="force the device applies to the hand [N] (its load stiffness term)"
    )
    stiffness_model: StiffnessModelName = Field("full", description=_MODEL_DOC)


class DirectionTarget(_Request):
    kind: Literal["direction"] = Field(description="stiffness along a direction")
    direction: Vec3 = Field(description="direction the hand is pushed along (any non-zero length)")
    stiffness: PositiveFinite = Field(description="stiffness felt along it [N/m]")
    along: AlongName = Field("force", description=_ALONG_DOC)


class BandTarget(_Request):
    kind: Literal["band"] = Field(description="a rubber band from the hand to an anchor")
    anchor: Vec3 = Field(description="the band's anchor point N [m]; the band runs hand -> N")
    stiffness: PositiveFinite = Field(description="the band's stiffness [N/m]")
    rest_length: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None,
        description="band rest length [m]: its pull k max(0, l - rest_length) toward the anchor "
        "enters the torque command",
    )
    along: AlongName = Field("force", description=_ALONG_DOC)


class MatrixTarget(_Request):
    kind: Literal["matrix"] = Field(description="a full 3x3 Cartesian stiffness")
    stiffness: Mat3 = Field(description="full Cartesian stiffness, symmetric positive definite [N/m]")


class MinStiffnessTarget(_Request):
    kind: Literal["min_stiffness"] = Field(description="lower bounds along directions, least pressure")
    directions: list[Vec3] = Field(min_length=1, max_length=16, description="non-zero directions")
    stiffness: list[PositiveFinite] = Field(
        min_length=1, max_length=16, description="least stiffness along each direction [N/m]"
    )


Target = Annotated[
    DirectionTarget | BandTarget | MatrixTarget | MinStiffnessTarget, Field(discriminator="kind")
]


class Previous(_Request):
    pressure_a: Vec4 = Field(description="previous point's bundle-a pressures [kPa]")
    pressure_b: Vec4 | None = Field(None, description="previous point's bundle-b pressures [kPa]")


class PlanRequest(PoseRequest):
    """Plan pressures at q (within the actuation ranges) for a stiffness target."""

    target: Target
    hand_force: Vec3 | None = Field(None, description="force the device applies to the hand [N]")
    objective: Objective = Field(
        "min_pressure",
        description="min_pressure: least total pressure; smooth: least change from previous",
    )
    previous: Previous | None = Field(
        None,
        description="the previous point: objective smooth's reference; with either objective, an "
        "answer cut at its deadline (timed_out) moves no bundle further from it than the valves go "
        "in one frame",
    )
    stiffness_model: StiffnessModelName = Field("full", description=_MODEL_DOC)
    pressure_weight: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None,
        description="smooth only: weight rho [kPa] of the total pressure added to the squared "
        "change; default from the parameter file (see /v1/model)",
    )
    deadline_ms: PositiveFinite | None = Field(
        None,
        description="wall-clock limit of this plan [ms], counted from its arrival; by default "
        "the service's plan_deadline_ms, at most its max_deadline_ms (see /v1/model limits: a "
        "longer one makes offline work independent of the machine's load). A plan stopped at "
        "it answers at once with status timed_out",
    )


_T_DOC = (
    "the client's clock when these pressures are to apply [s]. With the previous {what}'s t, the "
    "plan asks for no more pressure change from the previous {what}'s pressures than the valves "
    "make in between (/v1/model actuator.valve_max_rate); where that binds the status is "
    "rate_limited. t must increase from one {what} to the next"
)


class RenderFrame(_Request):
    """A stream message's part that plans it in the arm's rendering session (docs/api.md)."""

    qd: Vec4 | None = Field(
        None,
        description="joint velocities J1..J4 at q [rad/s]; default: estimated from the last two "
        "session messages' q and t",
    )
    hand_velocity: Vec3 | None = Field(
        None,
        description="the intended hand velocity [m/s] at intent_t (message frame), e.g. the "
        "exercise's nominal motion; default: the hand velocity of qd (or of its estimate)",
    )
    hand_acceleration: Vec3 | None = Field(
        None,
        description="the intended hand acceleration [m/s^2] at intent_t (message frame), never "
        "the measured one; with it (or hand_velocity) the arm's inverse dynamics of the intended "
        "motion is fed forward",
    )
    intent_t: Finite | None = Field(
        None,
        description="the time [s, the client's clock of t] at which hand_velocity and "
        "hand_acceleration hold (extrapolated at constant acceleration); default: t",
    )
    injected_energy: Finite | None = Field(
        None,
        description="the energy [J] the device has put into the user beyond the ideal band's, "
        "where the client measures it (the passivity observer's input: with twice the arm's "
        "kinetic energy above 0 it adds joint damping, and where that is at its most the "
        "feedforward and the valve lead back off); default: not measured (the observer holds)",
    )
    posture: Vec4 | None = Field(
        None,
        description="the posture reference [rad] of the redundant joint, within the actuation "
        "ranges: read when the session opens (default: that message's q); on a message that "
        "does not open it (no restart), a 422",
    )
    restart: bool = Field(
        False, description="open the arm's session anew at this message (its valves' state forgotten)"
    )


def message_id(value: Any) -> str | int | None:
    """A stream message's id as its answer can carry it: text UTF-8 can encode, or an integer
    from -2^63 to 2^64 - 1 (what JSON's encoders carry; a longer one, or a lone surrogate escape
    such as \\ud800, made the answer unencodable and closed the connection).

    Raises:
        ValueError: any other id, saying what to send."""
    if value is None:
        return None
    if isinstance(value, str):
        try:
            value.encode("utf-8")
        except UnicodeEncodeError:
            raise ValueError("the id must be text UTF-8 can carry (no lone surrogate like \\ud800)") from None
        return value
    if isinstance(value, int) and not isinstance(value, bool):
        if not -(2**63) <= value <= 2**64 - 1:
            raise ValueError("an integer id must lie within -2^63 .. 2^64 - 1; send a longer one as text")
        return value
    raise ValueError("the id must be text or an integer")


class StreamRequest(PlanRequest):
    """One WebSocket message: a plan request with an optional id echoed in the answer."""

    id: str | int | None = Field(
        None, description="echoed back in the answer: text, or an integer from -2^63 to 2^64 - 1"
    )
    t: Finite | None = Field(None, description=_T_DOC.format(what="message on this arm"))
    render: RenderFrame | None = Field(
        None,
        description="plan in the arm's rendering session (opt-in; docs/api.md): the service keeps "
        "the arm's state between messages (valves, posture reference, velocity estimate) and "
        "answers the valves' command that leads to the plan, with the intended motion's inverse "
        "dynamics fed forward. Needs t; the first such message on an arm opens the session",
    )

    @field_validator("id")
    @classmethod
    def _id_carried(cls, value: Any) -> str | int | None:
        return message_id(value)


class TrajectoryPoint(_Request):
    q: Vec4 | None = Field(
        None, description="joint angles [rad]; required, except with mode guide, where hand may stand for it"
    )
    hand: Vec3 | None = Field(
        None,
        description="mode guide only, instead of q: the hand position [m] in the request's frame; "
        "its joint angles are the inverse kinematics toward the request's posture, warm-started "
        "from the point before (the redundant joint follows one branch). A point out of reach, "
        "or a joint step between points beyond the parameter file's [planning] "
        "guide_max_joint_step, is refused (422, naming the point)",
    )
    target: Target
    hand_force: Vec3 | None = Field(None, description="force the device applies to the hand [N]")
    t: Finite | None = Field(None, description=_T_DOC.format(what="point"))


class TrajectoryRequest(_Request):
    arm: ArmName = Field("right", description="which arm")
    frame: FrameName = Field("robot", description="frame of every Cartesian input and output")
    objective: Objective = Field(
        "min_pressure",
        description="min_pressure: least total pressure; smooth: least change from the point before",
    )
    previous: Previous | None = Field(None, description="the point before the first, for smooth")
    stiffness_model: StiffnessModelName = Field("full", description=_MODEL_DOC)
    pressure_weight: Annotated[float, Field(ge=0, allow_inf_nan=False)] | None = Field(
        None, description="smooth only: weight rho [kPa] of the total pressure (see /v1/plan)"
    )
    deadline_ms: PositiveFinite | None = Field(
        None,
        description="wall-clock limit of each point's plan [ms]; by default the service's "
        "plan_deadline_ms, at most its max_deadline_ms (see /v1/model limits: trajectories "
        "planned for later should ask for it, so that their answers do not depend on the "
        "machine's load); a point stopped at it has status timed_out",
    )
    fields: list[str] | None = Field(
        None,
        min_length=1,
        max_length=64,
        description="compact answers: only these fields of each plan answer (e.g. status, "
        "pressure_a, pressure_b); default: every field",
    )
    mode: Literal["plan", "guide"] = Field(
        "plan",
        description="plan (default): each point's plan on its own (patient in charge); guide: "
        "robot in charge, planned offline: the points are a timed path (t on every point, at "
        "least 3, no hand_force, direction, matrix or min_stiffness targets: the guidance "
        "stiffness around each point); each point's pressures hold the arm at q with that "
        "stiffness, with the path's own dynamic torque (M q'' + C q' + D q', q' and q'' from "
        "the points' timing) fed forward, within the valves' reach from the point before; the "
        "answer's guide holds the commands to send, leading the valves' lag",
    )
    valve_lead: bool = Field(
        True,
        description="guide only: true (default): each command leads the valves' first-order lag "
        "so that their mean over each interval is the mean of its two points' plans (docs/api.md); "
        "false: each point's plan is its command",
    )
    posture: Vec4 | None = Field(
        None,
        description="guide only, for points given by hand: the preferred posture [rad] toward "
        "which the inverse kinematics resolves the redundant joint; default: the first point's "
        "q if it has one, else the middle of the actuation ranges",
    )
    wearer: WearerChoice | None = None
    points: list[TrajectoryPoint] = Field(min_length=1, description="points in order")


# -- responses ----------------------------------------------------------------------------------
class Health(_Response):
    status: Literal["ok"] = Field(description="always ok when the service answers")
    version: str = Field(description="exoserve version")
    parameters_sha256: str = Field(description="SHA-256 of the parameter file the service loaded")


class Error(_Response):
    detail: str = Field(description="what is wrong and how to fix it")
    errors: list[dict] | None = Field(None, description="each validation error: loc, msg, type")


class JointInfo(_Response):
    name: str = Field(description="URDF joint name")
    lower: float = Field(description="URDF lower limit [rad]")
    upper: float = Field(description="URDF upper limit [rad]")
    actuation_range: list[float] = Field(description="[qmin, qmax] the muscles can hold [rad]")
    pulley_radius: float = Field(description="[m]")
    muscles_a: int = Field(description="muscles in bundle a")
    muscles_b: int = Field(description="muscles in bundle b")


class ArmInfo(_Response):
    name: ArmName = Field(description="right or left")
    end_effector: str = Field(description="hand frame name in the URDF")
    joints: list[JointInfo] = Field(description="J1..J4, in the order of q")


class MuscleInfo(_Response):
    diameter: float = Field(description="[m]")
    nominal_length: float = Field(description="[m]")
    max_contraction: float = Field(description="Cmax = Ln - Lmin [m]")
    kappa0: float = Field(description="[N/m^2] per muscle")
    kappa1: float = Field(description="[N/(kPa m^2)] per muscle")


class ActuatorInfo(_Response):
    pressure_min: float = Field(description="[kPa]")
    pressure_max: float = Field(description="[kPa]")
    muscle: MuscleInfo = Field(description="one muscle's parameters")
    valve_time_constant: float = Field(
        description="[s] each bundle's pressure follows its command with this first-order lag (assumed)"
    )
    valve_max_rate: float = Field(
        description="[kPa/s] the fastest pressure change of a bundle's valve (assumed): with t, "
        "stream messages and trajectory points never ask for more"
    )


class Limits(_Response):
    max_body_bytes: int = Field(description="largest trajectory request body [bytes] (413 above)")
    max_message_bytes: int = Field(
        description="largest body of every other request and of a stream message [bytes] (413 "
        "above; the stream closes with 1009)"
    )
    max_streams: int = Field(description="most open streams per worker (then close code 1013)")
    max_trajectory_points: int = Field(description="most points per trajectory request")
    max_request_cost: float = Field(description="most planning work per trajectory request [units]")
    point_costs: dict[str, float] = Field(
        description="work units per point: by target kind, plus per_direction for each direction "
        "of a min_stiffness target; motion: a target along motion; smooth_factor: smooth "
        "multiplies direction and band points; with_t_at_least: a point with t (planned alone, "
        "within the valves' reach) costs at least this"
    )
    max_request_seconds: float = Field(
        description="longest a trajectory request may plan [s], counted from its arrival; then "
        "the answer holds the points planned so far (truncated, resume_from)"
    )
    plan_deadline_ms: float = Field(
        description="wall-clock limit of every plan [ms] by default (a request may ask for "
        "another with deadline_ms, up to max_deadline_ms); a plan stopped at it has status "
        "timed_out"
    )
    max_deadline_ms: float = Field(
        description="longest deadline_ms a request may ask for [ms] (offline work: a plan "
        "that never reaches its deadline gives the same answer on an idle and a loaded machine)"
    )
    deadline_margin_ms: float = Field(
        description="how long past a plan's deadline [ms] the service waits for the process "
        "planning it before answering itself (status timed_out, within the valves' one-frame "
        "reach of the known command)"
    )
    max_hand_force: float = Field(description="largest |hand_force| component [N]")
    min_target_stiffness: float = Field(description="[N/m]")
    max_target_stiffness: float = Field(description="[N/m]")


class WearerSegmentInfo(_Response):
    name: str = Field(description="upper_arm, forearm or hand")
    link: str = Field(description="the exo link it is strapped to (without the arm's prefix)")
    mass: float = Field(description="the whole segment's mass [kg] (the plan holds support of its weight)")
    length: float = Field(description="segment length its centre and radii are scaled by [m]")
    com: list[float] = Field(description="centre of mass in the link frame [m]")
    inertia_diagonal: list[float] = Field(description="inertia about the centre, link axes [kg m^2]")


class WearerInfo(_Response):
    sex: Literal["male", "female"]
    body_mass: float = Field(description="[kg]")
    height: float = Field(description="[m]")
    support: float = Field(description="share of the arm's weight the device carries [0, 1]")
    cuff_upper_arm: float = Field(description="from the shoulder joint centre [m]")
    cuff_forearm: float = Field(description="from the elbow joint centre [m]")
    com_reference: Literal["wearer", "link"]
    segments: list[WearerSegmentInfo]


class WearersInfo(_Response):
    default: str = Field(description="the profile a request without wearer gets ('none': the empty exo)")
    profiles: dict[str, WearerInfo] = Field(description="the parameter file's named wearers")
    support: str = Field(description="what support means")
    source: str = Field(description="where the segment table comes from")


class ModelInfo(_Response):
    name: str = Field(description="robot name (URDF)")
    version: str = Field(description="exoserve version")
    parameters_sha256: str = Field(description="SHA-256 of the parameter file the service loaded")
    base_frame: str = Field(description="URDF base link: origin midway between the shoulders")
    arms: list[ArmInfo]
    actuator: ActuatorInfo = Field(description="supply pressure range [kPa] and muscle parameters")
    frames: list[FrameName] = Field(description="accepted values of frame")
    objectives: list[Objective] = Field(description="accepted values of objective")
    target_kinds: list[str] = Field(description="accepted values of target.kind")
    stiffness_models: list[StiffnessModelName] = Field(description="accepted values of stiffness_model")
    along: list[AlongName] = Field(description="accepted values of target.along")
    statuses: dict[str, str] = Field(description="every plan status and what it means")
    planning: dict[str, float] = Field(
        description="planner settings: smooth_pressure_weight [kPa], stability_margin [N m/rad]"
    )
    limits: Limits = Field(description="input limits of this service")
    wearer: WearersInfo | None = Field(
        None, description="the wearers the service models (null: the parameter file has no [wearer])"
    )


class KinematicsResponse(_Response):
    position: list[float] = Field(description="hand position [m]")
    jacobian: list[list[float]] = Field(description="3 rows x 4: d position / d q [m/rad]")
    gravity_torque: list[float] = Field(description="torques holding the arm against gravity [N m]")


class EllipsoidOut(_Response):
    stiffness: list[float] = Field(description="principal stiffnesses, ascending [N/m]")
    axes: list[list[float]] = Field(
        description="axes[i]: unit axis of stiffness[i]; the rows are a right-handed basis (det +1)"
    )


class StiffnessResponse(_Response):
    status: Literal["ok", "unstable"] = Field(description="unstable: K is not positive definite")
    stable: bool = Field(description="the equilibrium is stable (K positive definite)")
    stiffness_model: StiffnessModelName = Field(description="the model that gave the stiffness")
    joint_torque: list[float] = Field(description="Q = r (Fb - Fa) [N m]")
    joint_stiffness: list[float] = Field(description="Kq = r^2 (ka + kb) [N m/rad]")
    joint_space_stiffness: list[list[float]] = Field(description="K = diag(Kq) + H [N m/rad]")
    gravity_stiffness: list[list[float]] = Field(description="dG/dq [N m/rad] (zero in joints)")
    load_stiffness: list[list[float]] = Field(description="d(J^T hand_force)/dq [N m/rad]")
    min_eigenvalue: float = Field(description="smallest eigenvalue of K [N m/rad]")
    cartesian_compliance: list[list[float]] | None = Field(description="Bc = J K^-1 J^T [m/N]")
    cartesian_stiffness: list[list[float]] | None = Field(description="Kc = Bc^-1 [N/m]")
    ellipsoid: EllipsoidOut | None
    bundle_force_a: list[float] = Field(description="[N]")
    bundle_force_b: list[float] = Field(description="[N]")
    bundle_stiffness_a: list[float] = Field(description="[N/m]")
    bundle_stiffness_b: list[float] = Field(description="[N/m]")


class PlanResponse(_Response):
    status: Status = Field(description="see /v1/model statuses")
    stiffness_model: StiffnessModelName = Field(description="the model that gave every stiffness")
    along: AlongName = Field(description="how achieved/target stiffness along c are measured")
    stable: bool = Field(description="the planned equilibrium is stable")
    min_eigenvalue: float = Field(description="smallest eigenvalue of K [N m/rad]")
    joint_space_stiffness: list[list[float]] = Field(description="K = diag(Kq) + H [N m/rad]")
    band_force: list[float] | None = Field(None, description="the band's pull [N] (rest_length)")
    principal_stiffness: list[float] | None = Field(None, description="reached, ascending [N/m]")
    target_principal_stiffness: list[float] | None = Field(None, description="asked, ascending [N/m]")
    message: str = Field(description="why the status is not ok (empty when ok)")
    pressure_a: list[float] = Field(description="bundle-a pressures [kPa]")
    pressure_b: list[float] = Field(description="bundle-b pressures [kPa]")
    joint_torque: list[float] = Field(description="torque the pressures produce [N m]")
    torque_command: list[float] = Field(description="gravity + J^T (hand_force + band_force) [N m]")
    joint_stiffness: list[float] = Field(description="[N m/rad]")
    joint_stiffness_min: list[float] = Field(description="least reachable per joint [N m/rad]")
    joint_stiffness_max: list[float] = Field(description="most reachable per joint [N m/rad]")
    cartesian_stiffness: list[list[float]] | None = Field(description="[N/m]; null when unstable")
    cartesian_compliance: list[list[float]] | None = Field(description="[m/N]; null when unstable")
    position: list[float] = Field(description="hand position [m]")
    achieved_stiffness: float | None = Field(
        None, description="stiffness along the target direction reached [N/m] (direction, band)"
    )
    target_stiffness: float | None = Field(None, description="stiffness asked for [N/m] (direction, band)")
    direction: list[float] | None = Field(None, description="unit target direction (direction, band)")
    achieved_along: list[float] | None = Field(None, description="per target direction [N/m]")
    target_along: list[float] | None = Field(None, description="per target direction [N/m]")
    residual: float | None = Field(None, description="relative compliance error (matrix)")
    infeasible_joints: list[str] = Field(description="joints that cannot hold their torque")
    uncapped_status: Status | None = Field(
        None,
        description="rate_limited answers only: the status the target's plan had before the "
        "valves' cap (e.g. saturated_high: out of the supply's reach as well); else null",
    )


class RenderAnswer(_Response):
    """What a rendering-session answer adds (its pressure_a, pressure_b are the command)."""

    plan_pressure_a: list[float] = Field(
        description="bundle-a pressures of the plan the command leads to [kPa]"
    )
    plan_pressure_b: list[float] = Field(
        description="bundle-b pressures of the plan the command leads to [kPa]"
    )
    q_ref: list[float] = Field(description="the reference posture the plan is for [rad]")
    feedforward_torque: list[float] = Field(
        description="the intended motion's inverse dynamics in the torque command [N m]"
    )
    alpha: float = Field(description="the passivity observer's share of feedforward and lead [1]")
    damping: float = Field(
        description="the joint damping the passivity observer adds at the measured joint velocity "
        "[N m s/rad]; its torque is in feedforward_torque"
    )
    opened: bool = Field(description="this message opened the session")


class StreamAnswer(PlanResponse):
    id: str | int | None = Field(None, description="the request's id")
    render: RenderAnswer | None = Field(
        None,
        description="rendering-session messages only: pressure_a and pressure_b are then the "
        "valves' command (the lead's), and this holds the plan it leads to",
    )


class StreamError(_Response):
    id: str | int | None = Field(None, description="the request's id, when it could be read")
    error: Error = Field(description="what is wrong and how to fix it")
    status_code: int = Field(description="the HTTP status the same request would get")


class GuideAnswer(_Response):
    t: list[float] = Field(description="each point's t [s]")
    q: list[list[float]] = Field(
        description="each point's joint angles [rad]: the given q, or the inverse kinematics of "
        "the given hand position"
    )
    command_a: list[list[float]] = Field(
        description="each point's command for bundles a [kPa], to send at its t and hold until "
        "the next point's (the last point: its own plan)"
    )
    command_b: list[list[float]] = Field(description="the same for bundles b [kPa]")
    torque_feedforward: list[list[float]] = Field(
        description="each point's dynamic torque fed forward, M q'' + C q' + D q' [N m] (in its "
        "torque_command)"
    )
    valve_lead: bool = Field(description="whether the commands lead the valves' lag")
    clipped_commands: int = Field(
        description="commands the supply range clipped (there the valves miss the next plan a little)"
    )


class TrajectoryResponse(_Response):
    points: list[PlanResponse | dict[str, Any]] = Field(
        description="one plan answer per point, in order (only the requested fields with "
        "fields); when truncated, the points before resume_from only"
    )
    truncated: bool = Field(
        False,
        description="true when planning stopped at the request's time limit "
        "(max_request_seconds, counted from its arrival): points holds the points planned "
        "before it, each as it would be planned without the limit",
    )
    resume_from: int | None = Field(
        None,
        description="when truncated: the index of the first point not planned; send the "
        "points from it again (with objective smooth, the last answer's pressures as previous)",
    )
    message: str | None = Field(
        None, description="when truncated: how far planning got, and how to resume or split"
    )
    guide: GuideAnswer | None = Field(
        None, description="mode guide only: the commands to send, one per point planned"
    )
