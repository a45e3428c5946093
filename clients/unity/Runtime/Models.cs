// Typed request and answer bodies of the exoserve v1 HTTP contract (clients/openapi.json).
// Class names equal the OpenAPI schema names; a test checks every JSON name below exists there.
// Units: SI, pressures in kPa, angles in radians; Cartesian values in the request's frame.
using System.Collections.Generic;
using Newtonsoft.Json;

namespace Exoserve
{
    public static class Frames
    {
        public const string Robot = "robot";
        public const string Unity = "unity";
    }

    public static class Arms
    {
        public const string Right = "right";
        public const string Left = "left";
    }

    public class Health
    {
        [JsonProperty("status")] public string Status;
    }

    public class Error
    {
        [JsonProperty("detail")] public string Detail;
    }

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

    public class ArmInfo
    {
        [JsonProperty("name")] public string Name;
        [JsonProperty("end_effector")] public string EndEffector;
        [JsonProperty("joints")] public List<JointInfo> Joints;
    }

    public class ActuatorInfo
    {
        [JsonProperty("pressure_min")] public double PressureMin;
        [JsonProperty("pressure_max")] public double PressureMax;
    }

    public class ModelInfo
    {
        [JsonProperty("name")] public string Name;
        [JsonProperty("version")] public string Version;
        [JsonProperty("base_frame")] public string BaseFrame;
        [JsonProperty("arms")] public List<ArmInfo> Arms;
        [JsonProperty("actuator")] public ActuatorInfo Actuator;
    }

    public class KinematicsRequest
    {
        [JsonProperty("arm")] public string Arm = Exoserve.Arms.Right;
        [JsonProperty("frame")] public string Frame = Frames.Unity;
        [JsonProperty("q")] public double[] Q;
    }

    public class KinematicsResponse
    {
        [JsonProperty("position")] public double[] Position;
        [JsonProperty("jacobian")] public double[][] Jacobian;
        [JsonProperty("gravity_torque")] public double[] GravityTorque;
    }

    public class StiffnessRequest
    {
        [JsonProperty("arm")] public string Arm = Exoserve.Arms.Right;
        [JsonProperty("frame")] public string Frame = Frames.Unity;
        [JsonProperty("q")] public double[] Q;
        [JsonProperty("pressure_a")] public double[] PressureA;
        [JsonProperty("pressure_b")] public double[] PressureB;
    }

    public class EllipsoidOut
    {
        [JsonProperty("stiffness")] public double[] Stiffness;
        [JsonProperty("axes")] public double[][] Axes;
    }

    public class StiffnessResponse
    {
        [JsonProperty("joint_torque")] public double[] JointTorque;
        [JsonProperty("joint_stiffness")] public double[] JointStiffness;
        [JsonProperty("cartesian_compliance")] public double[][] CartesianCompliance;
        [JsonProperty("cartesian_stiffness")] public double[][] CartesianStiffness;
        [JsonProperty("ellipsoid")] public EllipsoidOut Ellipsoid;
    }

    /// <summary>Base of the four target kinds (serialised with their own fields).</summary>
    public abstract class Target
    {
        [JsonProperty("kind")] public abstract string Kind { get; }
    }

    public class DirectionTarget : Target
    {
        public override string Kind { get { return "direction"; } }
        [JsonProperty("direction")] public double[] Direction;
        [JsonProperty("stiffness")] public double Stiffness;  // N/m
    }

    public class BandTarget : Target
    {
        public override string Kind { get { return "band"; } }
        [JsonProperty("anchor")] public double[] Anchor;  // m
        [JsonProperty("stiffness")] public double Stiffness;  // N/m
    }

    public class MatrixTarget : Target
    {
        public override string Kind { get { return "matrix"; } }
        [JsonProperty("stiffness")] public double[][] Stiffness;  // N/m, symmetric positive definite
    }

    public class MinStiffnessTarget : Target
    {
        public override string Kind { get { return "min_stiffness"; } }
        [JsonProperty("directions")] public double[][] Directions;
        [JsonProperty("stiffness")] public double[] Stiffness;  // N/m, one per direction
    }

    public class Previous
    {
        [JsonProperty("pressure_a")] public double[] PressureA;
        [JsonProperty("pressure_b", NullValueHandling = NullValueHandling.Ignore)] public double[] PressureB;
    }

    public class PlanRequest
    {
        [JsonProperty("arm")] public string Arm = Exoserve.Arms.Right;
        [JsonProperty("frame")] public string Frame = Frames.Unity;
        [JsonProperty("q")] public double[] Q;
        [JsonProperty("target")] public Target Target;
        [JsonProperty("hand_force", NullValueHandling = NullValueHandling.Ignore)] public double[] HandForce;
        [JsonProperty("objective")] public string Objective = "min_pressure";
        [JsonProperty("previous", NullValueHandling = NullValueHandling.Ignore)] public Previous Previous;
    }

    public class StreamRequest : PlanRequest
    {
        [JsonProperty("id", NullValueHandling = NullValueHandling.Ignore)] public long? Id;
    }

    public class PlanResponse
    {
        [JsonProperty("status")] public string Status;  // ok, saturated_low, saturated_high, infeasible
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
    }

    public class StreamAnswer : PlanResponse
    {
        [JsonProperty("id")] public long? Id;
    }

    public class TrajectoryPoint
    {
        [JsonProperty("q")] public double[] Q;
        [JsonProperty("target")] public Target Target;
        [JsonProperty("hand_force", NullValueHandling = NullValueHandling.Ignore)] public double[] HandForce;
    }

    public class TrajectoryRequest
    {
        [JsonProperty("arm")] public string Arm = Exoserve.Arms.Right;
        [JsonProperty("frame")] public string Frame = Frames.Unity;
        [JsonProperty("objective")] public string Objective = "min_pressure";
        [JsonProperty("points")] public List<TrajectoryPoint> Points;
    }

    public class TrajectoryResponse
    {
        [JsonProperty("points")] public List<PlanResponse> Points;
    }
}
