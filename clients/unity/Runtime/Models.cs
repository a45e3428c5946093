// Typed request and answer bodies of the exoserve v1 HTTP contract (clients/openapi.json).
// Class names equal the OpenAPI schema names; a test checks every JSON name below exists there.
// Units: SI, pressures in kPa, angles in radians; Cartesian values in the request's frame.
using System.Collections.Generic;
using Newtonsoft.Json;

namespace Exoserve
{
    [Preserve]
    public class Health
    {
        [JsonProperty("status")] public string Status;
        [JsonProperty("version")] public string Version;
        [JsonProperty("parameters_sha256")] public string ParametersSha256;
    }

    [Preserve]
    public class Error
    {
        [JsonProperty("detail")] public string Detail;
        [JsonProperty("errors")] public List<Dictionary<string, object>> Errors;
    }

    /// <summary>A stream message that could not be planned: the connection stays open.</summary>
    [Preserve]
    public class StreamError
    {
        [JsonProperty("id")] public MessageId? Id;  // the message's id, or null when it could not be read
        [JsonProperty("status_code")] public int StatusCode;
        [JsonProperty("error")] public Error Error;
    }

    [Preserve]
    public class MuscleInfo
    {
        [JsonProperty("diameter")] public double Diameter;              // m
        [JsonProperty("nominal_length")] public double NominalLength;   // m
        [JsonProperty("max_contraction")] public double MaxContraction; // m
        [JsonProperty("kappa0")] public double Kappa0;                  // N/m^2 per muscle
        [JsonProperty("kappa1")] public double Kappa1;                  // N/(kPa m^2) per muscle
    }

    [Preserve]
    public class Limits
    {
        [JsonProperty("max_body_bytes")] public long MaxBodyBytes;                // bytes: a trajectory request
        [JsonProperty("max_message_bytes")] public long MaxMessageBytes;          // bytes: any other request, a stream message
        [JsonProperty("max_streams")] public int MaxStreams;                      // open streams per worker
        [JsonProperty("max_trajectory_points")] public int MaxTrajectoryPoints;
        [JsonProperty("max_request_cost")] public double MaxRequestCost;
        [JsonProperty("point_costs")] public Dictionary<string, double> PointCosts;
        [JsonProperty("max_request_seconds")] public double MaxRequestSeconds;   // s
        [JsonProperty("plan_deadline_ms")] public double PlanDeadlineMs;         // ms: every plan's wall-clock limit
        [JsonProperty("max_deadline_ms")] public double MaxDeadlineMs;           // ms: the longest deadline_ms a request may ask for (offline work)
        [JsonProperty("deadline_margin_ms")] public double DeadlineMarginMs;     // ms: past its deadline the worker answers itself
        [JsonProperty("max_hand_force")] public double MaxHandForce;              // N
        [JsonProperty("min_target_stiffness")] public double MinTargetStiffness;  // N/m
        [JsonProperty("max_target_stiffness")] public double MaxTargetStiffness;  // N/m
    }

    [Preserve]
    public class JointInfo
    {
        [JsonProperty("name")] public string Name;
        [JsonProperty("lower")] public double Lower;
        [JsonProperty("upper")] public double Upper;
        [JsonProperty("actuation_range")] public double[] ActuationRange;
        [JsonProperty("pulley_radius")] public double PulleyRadius;
        [JsonProperty("muscles_a")] public int MusclesA;
        [JsonProperty("muscles_b")] public int MusclesB;
    }

    [Preserve]
    public class ArmInfo
    {
        [JsonProperty("name")] public string Name;
        [JsonProperty("end_effector")] public string EndEffector;
        [JsonProperty("joints")] public List<JointInfo> Joints;
    }

    [Preserve]
    public class ActuatorInfo
    {
        [JsonProperty("pressure_min")] public double PressureMin;
        [JsonProperty("pressure_max")] public double PressureMax;
        [JsonProperty("muscle")] public MuscleInfo Muscle;
        [JsonProperty("valve_time_constant")] public double ValveTimeConstant;  // s, assumed
        [JsonProperty("valve_max_rate")] public double ValveMaxRate;  // kPa/s, assumed
    }

    [Preserve]
    public class ModelInfo
    {
        [JsonProperty("name")] public string Name;
        [JsonProperty("version")] public string Version;
        [JsonProperty("base_frame")] public string BaseFrame;
        [JsonProperty("arms")] public List<ArmInfo> Arms;
        [JsonProperty("actuator")] public ActuatorInfo Actuator;
        [JsonProperty("parameters_sha256")] public string ParametersSha256;
        [JsonProperty("frames")] public List<string> Frames;
        [JsonProperty("objectives")] public List<string> Objectives;
        [JsonProperty("target_kinds")] public List<string> TargetKinds;
        [JsonProperty("stiffness_models")] public List<string> StiffnessModels;
        [JsonProperty("along")] public List<string> Along;
        [JsonProperty("statuses")] public Dictionary<string, string> Statuses;  // status -> meaning
        [JsonProperty("planning")] public Dictionary<string, double> Planning;
        [JsonProperty("limits")] public Limits Limits;
        [JsonProperty("wearer")] public WearersInfo Wearer;  // null: the parameter file has no [wearer]
    }

    /// <summary>One segment of a wearer's arm, in its exo link's frame (de Leva 1996, scaled).</summary>
    [Preserve]
    public class WearerSegmentInfo
    {
        [JsonProperty("name")] public string Name;                 // upper_arm, forearm, hand
        [JsonProperty("link")] public string Link;                 // the exo link it is strapped to
        [JsonProperty("mass")] public double Mass;                 // kg, the whole segment
        [JsonProperty("length")] public double Length;             // m
        [JsonProperty("com")] public double[] Com;                 // m, link frame
        [JsonProperty("inertia_diagonal")] public double[] InertiaDiagonal;  // kg m^2, about the centre
    }

    [Preserve]
    public class WearerInfo
    {
        [JsonProperty("sex")] public string Sex;
        [JsonProperty("body_mass")] public double BodyMass;         // kg
        [JsonProperty("height")] public double Height;              // m
        [JsonProperty("support")] public double Support;            // share of the arm's weight the device carries, [0, 1]
        [JsonProperty("cuff_upper_arm")] public double CuffUpperArm; // m from the shoulder joint centre
        [JsonProperty("cuff_forearm")] public double CuffForearm;    // m from the elbow joint centre
        [JsonProperty("com_reference")] public string ComReference;  // wearer or link
        [JsonProperty("segments")] public List<WearerSegmentInfo> Segments;
    }

    [Preserve]
    public class WearersInfo
    {
        [JsonProperty("default")] public string Default;            // "none": the empty exo
        [JsonProperty("profiles")] public Dictionary<string, WearerInfo> Profiles;
        [JsonProperty("support")] public string Support;            // what support means
        [JsonProperty("source")] public string Source;
    }

    /// <summary>A request's own wearer: the fields set here over those of Profile (every field
    /// is needed when no profile is named). A request's Wearer may instead be a profile name.</summary>
    [Preserve]
    public class Wearer
    {
        [JsonProperty("profile", NullValueHandling = NullValueHandling.Ignore)] public string Profile;
        [JsonProperty("sex", NullValueHandling = NullValueHandling.Ignore)] public string Sex;  // male or female
        [JsonProperty("body_mass", NullValueHandling = NullValueHandling.Ignore)] public double? BodyMass;  // kg
        [JsonProperty("height", NullValueHandling = NullValueHandling.Ignore)] public double? Height;       // m
        [JsonProperty("support", NullValueHandling = NullValueHandling.Ignore)] public double? Support;     // [0, 1]
        [JsonProperty("cuff_upper_arm", NullValueHandling = NullValueHandling.Ignore)] public double? CuffUpperArm;  // m
        [JsonProperty("cuff_forearm", NullValueHandling = NullValueHandling.Ignore)] public double? CuffForearm;     // m
        [JsonProperty("com_reference", NullValueHandling = NullValueHandling.Ignore)] public string ComReference;
    }

    [Preserve]
    public class KinematicsRequest
    {
        [JsonProperty("arm")] public Arm Arm = Arm.Right;
        [JsonProperty("frame")] public Frame Frame = Frame.Unity;
        [JsonProperty("q")] public double[] Q;
        // the wearer's arm in the model: a profile name (string, see ModelInfo.Wearer) or a Wearer; null: the default
        [JsonProperty("wearer", NullValueHandling = NullValueHandling.Ignore)] public object Wearer;
    }

    [Preserve]
    public class KinematicsResponse
    {
        [JsonProperty("position")] public double[] Position;
        [JsonProperty("jacobian")] public double[][] Jacobian;
        [JsonProperty("gravity_torque")] public double[] GravityTorque;
    }

    [Preserve]
    public class StiffnessRequest
    {
        [JsonProperty("arm")] public Arm Arm = Arm.Right;
        [JsonProperty("frame")] public Frame Frame = Frame.Unity;
        [JsonProperty("q")] public double[] Q;
        [JsonProperty("pressure_a")] public double[] PressureA;
        [JsonProperty("pressure_b")] public double[] PressureB;
        [JsonProperty("hand_force", NullValueHandling = NullValueHandling.Ignore)] public double[] HandForce;
        [JsonProperty("stiffness_model")] public StiffnessModel StiffnessModel = StiffnessModel.Full;
        // the wearer's arm in the model: a profile name (string, see ModelInfo.Wearer) or a Wearer; null: the default
        [JsonProperty("wearer", NullValueHandling = NullValueHandling.Ignore)] public object Wearer;
    }

    [Preserve]
    public class EllipsoidOut
    {
        [JsonProperty("stiffness")] public double[] Stiffness;
        [JsonProperty("axes")] public double[][] Axes;
    }

    [Preserve]
    public class StiffnessResponse
    {
        [JsonProperty("status")] public PlanStatus Status;  // Ok, or Unstable (no Cartesian stiffness)
        [JsonProperty("stable")] public bool Stable;
        [JsonProperty("stiffness_model")] public StiffnessModel StiffnessModel;
        [JsonProperty("joint_space_stiffness")] public double[][] JointSpaceStiffness;  // N m/rad
        [JsonProperty("gravity_stiffness")] public double[][] GravityStiffness;
        [JsonProperty("load_stiffness")] public double[][] LoadStiffness;
        [JsonProperty("min_eigenvalue")] public double MinEigenvalue;
        [JsonProperty("bundle_force_a")] public double[] BundleForceA;          // N
        [JsonProperty("bundle_force_b")] public double[] BundleForceB;
        [JsonProperty("bundle_stiffness_a")] public double[] BundleStiffnessA;  // N/m
        [JsonProperty("bundle_stiffness_b")] public double[] BundleStiffnessB;
        [JsonProperty("joint_torque")] public double[] JointTorque;
        [JsonProperty("joint_stiffness")] public double[] JointStiffness;
        [JsonProperty("cartesian_compliance")] public double[][] CartesianCompliance;
        [JsonProperty("cartesian_stiffness")] public double[][] CartesianStiffness;
        [JsonProperty("ellipsoid")] public EllipsoidOut Ellipsoid;
    }

    /// <summary>Base of the four target kinds (serialised with their own fields).</summary>
    [Preserve]
    public abstract class Target
    {
        [JsonProperty("kind")] public abstract string Kind { get; }
    }

    [Preserve]
    public class DirectionTarget : Target
    {
        public override string Kind { get { return "direction"; } }
        [JsonProperty("direction")] public double[] Direction;
        [JsonProperty("stiffness")] public double Stiffness;  // N/m
        [JsonProperty("along")] public Along Along = Along.Force;
    }

    [Preserve]
    public class BandTarget : Target
    {
        public override string Kind { get { return "band"; } }
        [JsonProperty("anchor")] public double[] Anchor;  // m
        [JsonProperty("stiffness")] public double Stiffness;  // N/m
        [JsonProperty("rest_length", NullValueHandling = NullValueHandling.Ignore)] public double? RestLength;  // m: the band pulls
        [JsonProperty("along")] public Along Along = Along.Force;
    }

    [Preserve]
    public class MatrixTarget : Target
    {
        public override string Kind { get { return "matrix"; } }
        [JsonProperty("stiffness")] public double[][] Stiffness;  // N/m, symmetric positive definite
    }

    [Preserve]
    public class MinStiffnessTarget : Target
    {
        public override string Kind { get { return "min_stiffness"; } }
        [JsonProperty("directions")] public double[][] Directions;
        [JsonProperty("stiffness")] public double[] Stiffness;  // N/m, one per direction
    }

    [Preserve]
    public class Previous
    {
        [JsonProperty("pressure_a")] public double[] PressureA;
        [JsonProperty("pressure_b", NullValueHandling = NullValueHandling.Ignore)] public double[] PressureB;
    }

    [Preserve]
    public class PlanRequest
    {
        [JsonProperty("arm")] public Arm Arm = Arm.Right;
        [JsonProperty("frame")] public Frame Frame = Frame.Unity;
        [JsonProperty("q")] public double[] Q;
        [JsonProperty("target")] public Target Target;
        [JsonProperty("hand_force", NullValueHandling = NullValueHandling.Ignore)] public double[] HandForce;
        [JsonProperty("objective")] public Objective Objective = Objective.MinPressure;
        [JsonProperty("previous", NullValueHandling = NullValueHandling.Ignore)] public Previous Previous;
        [JsonProperty("stiffness_model")] public StiffnessModel StiffnessModel = StiffnessModel.Full;
        [JsonProperty("pressure_weight", NullValueHandling = NullValueHandling.Ignore)] public double? PressureWeight;  // kPa
        // ms: a shorter wall-clock limit than the service's plan_deadline_ms; past it: timed_out
        [JsonProperty("deadline_ms", NullValueHandling = NullValueHandling.Ignore)] public double? DeadlineMs;
        // the wearer's arm in the model: a profile name (string, see ModelInfo.Wearer) or a Wearer; null: the default
        [JsonProperty("wearer", NullValueHandling = NullValueHandling.Ignore)] public object Wearer;
    }

    [Preserve]
    public class StreamRequest : PlanRequest
    {
        [JsonProperty("id", NullValueHandling = NullValueHandling.Ignore)] public MessageId? Id;  // a string or an integer
        // s, the client's clock: with the previous message's t on this arm, no more pressure
        // change than the valves make in between (status rate_limited where that binds)
        [JsonProperty("t", NullValueHandling = NullValueHandling.Ignore)] public double? T;
        // set: plan in the arm's rendering session (needs T; the answer's pressures are the
        // valves' command that leads to the plan, Render holds the plan)
        [JsonProperty("render", NullValueHandling = NullValueHandling.Ignore)] public RenderFrame Render;
    }

    // A stream message's rendering-session part; every field optional (frame: the message's).
    [Preserve]
    public class RenderFrame
    {
        [JsonProperty("qd", NullValueHandling = NullValueHandling.Ignore)] public double[] Qd;  // rad/s, J1..J4
        // m/s and m/s^2: the intended hand motion at IntentT (default the message's t)
        [JsonProperty("hand_velocity", NullValueHandling = NullValueHandling.Ignore)] public double[] HandVelocity;
        [JsonProperty("hand_acceleration", NullValueHandling = NullValueHandling.Ignore)] public double[] HandAcceleration;
        [JsonProperty("intent_t", NullValueHandling = NullValueHandling.Ignore)] public double? IntentT;  // s
        // J, the energy put into the user beyond the ideal band's, where measured
        [JsonProperty("injected_energy", NullValueHandling = NullValueHandling.Ignore)] public double? InjectedEnergy;
        // rad: the redundant joint's reference, read when the session opens (default: q)
        [JsonProperty("posture", NullValueHandling = NullValueHandling.Ignore)] public double[] Posture;
        [JsonProperty("restart")] public bool Restart;  // open the session anew
    }

    [Preserve]
    public class RenderAnswer
    {
        [JsonProperty("plan_pressure_a")] public double[] PlanPressureA;  // kPa, the plan led to
        [JsonProperty("plan_pressure_b")] public double[] PlanPressureB;
        [JsonProperty("q_ref")] public double[] QRef;  // rad, the posture planned at
        [JsonProperty("feedforward_torque")] public double[] FeedforwardTorque;  // N m
        [JsonProperty("alpha")] public double Alpha;  // the passivity observer's share
        [JsonProperty("damping")] public double Damping;  // N m s/rad, the observer's added joint damping
        [JsonProperty("opened")] public bool Opened;  // this message opened the session
    }

    [Preserve]
    public class PlanResponse
    {
        [JsonProperty("status")] public PlanStatus Status;
        [JsonProperty("stiffness_model")] public StiffnessModel StiffnessModel;
        [JsonProperty("along")] public Along? Along;  // null without a direction
        [JsonProperty("stable")] public bool? Stable;
        [JsonProperty("min_eigenvalue")] public double? MinEigenvalue;
        [JsonProperty("joint_space_stiffness")] public double[][] JointSpaceStiffness;
        [JsonProperty("joint_stiffness_min")] public double[] JointStiffnessMin;  // N m/rad
        [JsonProperty("joint_stiffness_max")] public double[] JointStiffnessMax;
        [JsonProperty("achieved_along")] public double[] AchievedAlong;  // N/m, per direction
        [JsonProperty("target_along")] public double[] TargetAlong;
        [JsonProperty("band_force")] public double[] BandForce;  // N, with a rest length
        [JsonProperty("principal_stiffness")] public double[] PrincipalStiffness;  // matrix targets
        [JsonProperty("target_principal_stiffness")] public double[] TargetPrincipalStiffness;
        [JsonProperty("message")] public string Message;
        [JsonProperty("pressure_a")] public double[] PressureA;
        [JsonProperty("pressure_b")] public double[] PressureB;
        [JsonProperty("joint_torque")] public double[] JointTorque;
        [JsonProperty("torque_command")] public double[] TorqueCommand;
        [JsonProperty("joint_stiffness")] public double[] JointStiffness;
        [JsonProperty("cartesian_stiffness")] public double[][] CartesianStiffness;
        [JsonProperty("cartesian_compliance")] public double[][] CartesianCompliance;
        [JsonProperty("position")] public double[] Position;
        [JsonProperty("achieved_stiffness")] public double? AchievedStiffness;
        [JsonProperty("target_stiffness")] public double? TargetStiffness;
        [JsonProperty("direction")] public double[] Direction;
        [JsonProperty("residual")] public double? Residual;
        [JsonProperty("infeasible_joints")] public List<string> InfeasibleJoints;
        // RateLimited answers only: the status the target's plan had before the valves' cap
        // (SaturatedHigh: out of the supply's reach as well); null otherwise
        [JsonProperty("uncapped_status")] public PlanStatus? UncappedStatus;
    }

    [Preserve]
    public class StreamAnswer : PlanResponse
    {
        [JsonProperty("id")] public MessageId? Id;
        [JsonProperty("render")] public RenderAnswer Render;  // rendering-session answers only
    }

    [Preserve]
    public class TrajectoryPoint
    {
        [JsonProperty("q", NullValueHandling = NullValueHandling.Ignore)] public double[] Q;
        // m, mode "guide" only, instead of Q: the hand position (request frame); the service's IK
        // toward the request's Posture gives its joint angles (GuideAnswer.Q)
        [JsonProperty("hand", NullValueHandling = NullValueHandling.Ignore)] public double[] Hand;
        [JsonProperty("target")] public Target Target;
        [JsonProperty("hand_force", NullValueHandling = NullValueHandling.Ignore)] public double[] HandForce;
        // s, the client's clock: with the previous point's t, no more pressure change than the
        // valves make in between (status rate_limited where that binds)
        [JsonProperty("t", NullValueHandling = NullValueHandling.Ignore)] public double? T;
    }

    [Preserve]
    public class TrajectoryRequest
    {
        [JsonProperty("arm")] public Arm Arm = Arm.Right;
        [JsonProperty("frame")] public Frame Frame = Frame.Unity;
        [JsonProperty("objective")] public Objective Objective = Objective.MinPressure;
        [JsonProperty("points")] public List<TrajectoryPoint> Points;
        [JsonProperty("stiffness_model")] public StiffnessModel StiffnessModel = StiffnessModel.Full;
        [JsonProperty("pressure_weight", NullValueHandling = NullValueHandling.Ignore)] public double? PressureWeight;
        [JsonProperty("deadline_ms", NullValueHandling = NullValueHandling.Ignore)] public double? DeadlineMs;  // ms, per point
        [JsonProperty("previous", NullValueHandling = NullValueHandling.Ignore)] public Previous Previous;
        [JsonProperty("fields", NullValueHandling = NullValueHandling.Ignore)] public List<string> Fields;  // compact answers
        // the wearer's arm in the model: a profile name (string, see ModelInfo.Wearer) or a Wearer; null: the default
        [JsonProperty("wearer", NullValueHandling = NullValueHandling.Ignore)] public object Wearer;
        /// <summary>"plan" (default): each point on its own; "guide": robot in charge, the points a
        /// timed path (t on every point, at least 3), the answer's Guide the commands to send.</summary>
        [JsonProperty("mode")] public string Mode = "plan";
        // guide: the commands lead the valves' lag (null: the service's default, true); only mode
        // "guide" takes it (the service refuses it on other modes), so it is sent only when set
        [JsonProperty("valve_lead", NullValueHandling = NullValueHandling.Ignore)] public bool? ValveLead;
        // rad, guide with Hand points: the preferred posture of the redundant joint (null: the service's default)
        [JsonProperty("posture", NullValueHandling = NullValueHandling.Ignore)] public double[] Posture;
    }

    /// <summary>A guided trajectory's commands (mode "guide"): per point, what to send at its t and
    /// hold until the next point's [kPa], and the dynamic torque fed forward [N m].</summary>
    [Preserve]
    public class GuideAnswer
    {
        [JsonProperty("t")] public List<double> T;                        // s, each point's t
        [JsonProperty("q")] public List<double[]> Q;                      // rad, each point's joint angles (the IK's for Hand points)
        [JsonProperty("command_a")] public List<double[]> CommandA;       // kPa, 4 per point
        [JsonProperty("command_b")] public List<double[]> CommandB;       // kPa, 4 per point
        [JsonProperty("torque_feedforward")] public List<double[]> TorqueFeedforward;  // N m
        [JsonProperty("valve_lead")] public bool ValveLead;
        [JsonProperty("clipped_commands")] public int ClippedCommands;    // clipped at the supply range
    }

    [Preserve]
    public class TrajectoryResponse
    {
        [JsonProperty("points")] public List<PlanResponse> Points;
        /// <summary>The trajectory reached its time limit (max_request_seconds): Points are the
        /// points planned; send the rest again from ResumeFrom (with previous: the last point's
        /// pressures, for smooth).</summary>
        [JsonProperty("truncated")] public bool Truncated;
        [JsonProperty("resume_from")] public int? ResumeFrom;   // the first point not planned, when truncated
        [JsonProperty("message")] public string Message;        // why it was truncated, when it was
        [JsonProperty("guide")] public GuideAnswer Guide;       // mode "guide" only: the commands
    }
}
