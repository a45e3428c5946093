// Sample: a hand pulled by a virtual rubber band. Each frame it sends the arm's joint angles and
// the band's anchor (relative to the exoskeleton's base, Unity axes, metres) over the plan
// stream, and commands the returned muscle pressures: PressureA / PressureB below, which a valve
// controller reads. When answers stop it says so and ramps to the safe command (PlanSession);
// when this script's own frame code fails (say a 3-entry jointAngles after an inspector edit) the
// command turns safe at once; from safe, it ramps back up to the next plan.
// The hand Transform follows /v1/kinematics (over HTTP: UnityWebRequest), and the band and the
// stiffness ellipsoid the plan gives are drawn at runtime (a LineRenderer and a scaled sphere:
// PlanVisuals, seen in a build and in a headset) and as Gizmos in the Editor.
// For a component that takes its settings from an asset, see ExoserveHaptics (Runtime/).
#if UNITY_5_3_OR_NEWER
using System;
using System.Threading;
using UnityEngine;

namespace Exoserve.Samples
{
    public class RubberBandHand : MonoBehaviour
    {
        [Header("Service")]
        public string serviceUrl = "http://127.0.0.1:8000";
        public string apiKey = "";
        [Tooltip("Per message [s]: past it the stream is reopened")]
        public float timeoutSeconds = 0.5f;
        [Tooltip("RenderingSession (on here): the service keeps the arm's state, leads the valves and feeds the motion's dynamics forward")]
        public SessionOptions session = new SessionOptions { RenderingSession = true };

        [Header("Exoskeleton")]
        public Arm arm = Arm.Right;
        [Tooltip("Placed at the exoskeleton's torso frame (midway between the shoulders), "
                 + "Unity axes: the service's 'unity' frame is this Transform's local frame")]
        public Transform robotBase;
        [Tooltip("Follows the hand position of /v1/kinematics")]
        public Transform hand;
        [Tooltip("Joint angles J1..J4 [rad], e.g. from the exoskeleton's encoders")]
        public double[] jointAngles = { 0.7, 0.26, 0.78, 0.17 };

        [Header("Band")]
        public Transform anchor;                       // the band's fixed end
        public float bandStiffness = 100f;             // N/m
        public Objective objective = Objective.Smooth; // small pressure steps for slow valves

        [Header("Intended motion (rendering session)")]
        [Tooltip("Send the hand's intended velocity and acceleration each frame (set them from the exercise's nominal "
                 + "motion): the service feeds the arm's dynamics of that motion forward. Without them it feeds none "
                 + "(the band then renders 6.9 % RMS of its swing off at 0.3 m/s in the service's simulation, 1.4 % "
                 + "with them; 18 % and 3.2 % at 1 m/s)")]
        public bool sendIntendedMotion = false;
        [Tooltip("The hand's intended velocity [m/s], world axes (the exercise's nominal motion at this frame; "
                 + "into robotBase's axes and scale, as the anchor; sent in rendering sessions only)")]
        public Vector3 intendedHandVelocity;
        [Tooltip("The hand's intended acceleration [m/s^2], world axes")]
        public Vector3 intendedHandAcceleration;
        [Tooltip("Softest semi-axis of the drawn ellipsoid [m]")]
        public float ellipsoidSize = 0.1f;
        [Tooltip("Draw the band (LineRenderer) and the ellipsoid (a sphere mesh) at runtime: builds "
                 + "and headsets show no Gizmos")]
        public bool drawAtRuntime = true;
        public Material bandMaterial;                  // optional; else an unlit one
        public Material ellipsoidMaterial;             // optional; a transparent one suits it

        [Header("Command (read by the valve controller)")]
        public double[] pressureA = new double[4];     // kPa
        public double[] pressureB = new double[4];     // kPa
        public CommandKind command;
        public ConnectionState connection;
        public string status = "not started";

        ExoserveClient client;
        PlanSession planner;
        PlanVisuals visuals;
        InFlight<KinematicsResponse> kinematics;
        CancellationTokenSource lifetime;
        // Made once and updated in place: no request objects per frame.
        readonly StreamRequest request = new StreamRequest
        {
            Frame = Frame.Unity,
            Q = new double[4],
            Target = new BandTarget { Anchor = new double[3] },
        };
        // The rendering session's part, sent while sendIntendedMotion is on (Unity axes of robotBase).
        readonly RenderFrame intent = new RenderFrame { HandVelocity = new double[3], HandAcceleration = new double[3] };
        readonly KinematicsRequest kinematicsRequest = new KinematicsRequest { Frame = Frame.Unity, Q = new double[4] };
        readonly double[] kinematicsSent = new double[4];
        EllipsoidOut ellipsoid;
        PlanResponse drawn;
        string fault;  // what failed in the last Update, or null
        string hud = "";

        /// <summary>The session (state, answer age, counters), null before Start.</summary>
        public PlanSession Planner { get { return planner; } }

        /// <summary>The runtime drawing (null when drawAtRuntime is off, or before Start).</summary>
        public PlanVisuals Visuals { get { return visuals; } }

        void Start()
        {
            lifetime = new CancellationTokenSource();
            for (int i = 0; i < 4; i++) pressureA[i] = pressureB[i] = 0.0;  // vented until a session runs
            try
            {
                client = new ExoserveClient(serviceUrl, string.IsNullOrEmpty(apiKey) ? null : apiKey, timeoutSeconds);
                planner = new PlanSession(client, session, Debug.LogWarning);
            }
            catch (ArgumentException e)  // the URL, the key, the timeout or the session's settings: what to fix
            {
                fault = "settings refused: " + e.Message;
                hud = "exoserve: " + fault;
                Debug.LogError("exoserve: " + fault);
                if (client != null) client.Dispose();
                client = null;
                return;
            }
            kinematics = new InFlight<KinematicsResponse>(() => Time.realtimeSinceStartup);
            for (int i = 0; i < 4; i++) pressureA[i] = pressureB[i] = session.SafePressure;
            if (drawAtRuntime) visuals = new PlanVisuals(robotBase, bandMaterial, ellipsoidMaterial);
        }

        void Update()
        {
            if (planner == null) return;
            try
            {
                if (robotBase == null || anchor == null)
                    throw new InvalidOperationException("robotBase and anchor must both be set");
                if (jointAngles == null || jointAngles.Length != 4)
                    throw new InvalidOperationException("jointAngles has " + (jointAngles == null ? 0 : jointAngles.Length)
                                                        + " entries; it needs 4 (J1..J4, rad)");
                Array.Copy(jointAngles, request.Q, 4);
                request.Arm = arm;
                request.Objective = objective;
                var band = (BandTarget)request.Target;
                // Positions relative to the robot base, in Unity axes (metres).
                robotBase.InverseTransformPoint(anchor.position).CopyTo(band.Anchor);
                band.Stiffness = bandStiffness;
                if (sendIntendedMotion)
                {
                    // the request's frame is robotBase's: directions into its axes
                    robotBase.InverseTransformVector(intendedHandVelocity).CopyTo(intent.HandVelocity);
                    robotBase.InverseTransformVector(intendedHandAcceleration).CopyTo(intent.HandAcceleration);
                    request.Render = intent;
                }
                else request.Render = null;  // the session sends an empty one: no feedforward
                planner.Tick(request);
                FollowHand();
                fault = null;
            }
            catch (Exception e)
            {
                // Whatever failed (an inspector edit, a missing Transform), the plans in hand are
                // for a pose this frame no longer vouches for: the command turns safe and ramps.
                fault = e.Message;
                planner.Fault(e);
            }
            if (pressureA == null || pressureA.Length != 4) pressureA = new double[4];
            if (pressureB == null || pressureB.Length != 4) pressureB = new double[4];
            command = planner.ReadCommand(pressureA, pressureB);
            connection = planner.State;
            status = Describe();
            Draw();
            // Send pressureA / pressureB to the valve controller here.
        }

        void Draw()
        {
            if (visuals == null) return;
            if (robotBase == null || anchor == null)
            {
                visuals.Hide();
                return;
            }
            var handAt = hand != null ? hand.position : robotBase.position;
            visuals.Update(robotBase, command, planner.CommandPlan, handAt, anchor.position,
                           robotBase.InverseTransformPoint(handAt), ellipsoidSize);
        }

        void OnDisable()
        {
            if (visuals != null) visuals.Hide();  // the session ages to Safe on its own
        }

        string Describe()
        {
            var followed = planner.CommandPlan;
            switch (command)
            {
                case CommandKind.Plan: return StatusOf(followed);
                case CommandKind.Ramp: return "ramping to the plan (" + StatusOf(followed) + ")";
                case CommandKind.Slewing: return "slewing to the plan at the valves' rate (" + StatusOf(followed) + ")";
                case CommandKind.Hold: return "stale: holding the last plan (" + Age() + ")";
                default:
                    return "safe: ramping to " + session.SafePressure + " kPa ("
                           + (fault != null ? "this script failed: " + fault
                                            : planner.LastAnswer == null ? "no answer yet" : Age()) + ")";
            }
        }

        static string StatusOf(PlanResponse plan)
        {
            return plan == null ? "no plan" : ContractEnumConverter.Wire(plan.Status);
        }

        string Age() { return "no answer for " + planner.AnswerAge.ToString("0.00") + " s"; }

        void FollowHand()
        {
            switch (kinematics.Poll())
            {
                case Outcome.Running:
                    return;
                case Outcome.Answered:
                    if (hand != null) hand.position = robotBase.TransformPoint(kinematics.Value.PositionVector());
                    return;
                case Outcome.Failed:
                    if (!(kinematics.Error is OperationCanceledException))
                        planner.Log.Write("kinematics", "exoserve kinematics: " + kinematics.Error.Message);
                    return;
            }
            bool moved = kinematics.Value == null;
            for (int i = 0; i < 4; i++) moved |= jointAngles[i] != kinematicsSent[i];
            // While the link is down the hand stays where it was (no request per frame).
            if (!moved || planner.State == ConnectionState.Disconnected) return;
            Array.Copy(jointAngles, kinematicsRequest.Q, 4);
            Array.Copy(jointAngles, kinematicsSent, 4);
            kinematicsRequest.Arm = arm;
            var token = lifetime.Token;
            kinematics.TryStart(() => client.KinematicsAsync(kinematicsRequest, token));
        }

        void OnDrawGizmos()
        {
            if (robotBase == null || anchor == null) return;
            var handAt = hand != null ? hand.position : robotBase.position;
            Gizmos.matrix = Matrix4x4.identity;
            Gizmos.color = command == CommandKind.Plan ? Color.yellow : Color.red;
            Gizmos.DrawLine(handAt, anchor.position);
            var answer = planner == null ? null : planner.CommandPlan;
            if (answer == null || answer.CartesianStiffness == null || command == CommandKind.Safe) return;
            if (!ReferenceEquals(answer, drawn))
            {
                ellipsoid = Ellipsoid.FromStiffness(answer.CartesianStiffness);
                drawn = answer;
            }
            Matrix4x4 local;
            if (!ellipsoid.TryEllipsoidMatrix(robotBase.InverseTransformPoint(handAt), ellipsoidSize, out local)) return;
            Gizmos.matrix = robotBase.localToWorldMatrix * local;
            Gizmos.color = Color.cyan;
            Gizmos.DrawWireSphere(Vector3.zero, 1f);
            Gizmos.matrix = Matrix4x4.identity;
        }

        void OnGUI()
        {
            if (planner == null) return;
            var followed = planner.CommandPlan;
            hud = "exoserve " + serviceUrl + " (" + (planner.UsesStream ? "stream" : "HTTP") + ", " + arm + ")\n"
                  + "link: " + planner.State + ", answer age "
                  + (double.IsInfinity(planner.AnswerAge) ? "-" : planner.AnswerAge.ToString("0.000") + " s") + "\n"
                  + "command: " + command + ": " + status
                  + (followed != null && followed.Status != PlanStatus.Ok && !string.IsNullOrEmpty(followed.Message)
                         ? "\nplan: " + followed.Message : "")
                  + (planner.LastError == null ? "" : "\nlast error: " + planner.LastError);
            GUI.Label(new Rect(10, 10, 640, 110), hud);
        }

        void OnDestroy()
        {
            // Cancels what is in flight; closes the stream without waiting (nothing blocks).
            if (lifetime != null) lifetime.Cancel();
            if (planner != null) planner.Dispose();
            if (client != null) client.Dispose();
            if (visuals != null) visuals.Dispose();
        }
    }
}
#endif
