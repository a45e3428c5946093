// A drop-in component: add it to a GameObject, give it an ExoserveSettings asset, the robot base,
// the band's anchor and the arm's joint angles (from the encoders), and read the command it keeps
// (pressureA / pressureB, kPa) in your valve code. It plans a band at the hand through a
// PlanSession (the same ramps, staleness and safe command as the sample), moves the hand to
// /v1/kinematics, and draws the band and the stiffness ellipsoid at runtime (PlanVisuals), and
// as Gizmos in the Editor. Settings with problems (SettingsCheck) are logged and nothing is sent:
// the command stays at the safe pressure.
#if UNITY_5_3_OR_NEWER
using System;
using System.Threading;
using UnityEngine;

namespace Exoserve
{
    public class ExoserveHaptics : MonoBehaviour
    {
        [Tooltip("Create one with Assets > Create > Exoserve > Settings")]
        public ExoserveSettings settings;
        [Tooltip("At the exoskeleton's torso frame (midway between the shoulders), Unity axes")]
        public Transform robotBase;
        [Tooltip("The band's fixed end")]
        public Transform anchor;
        [Tooltip("Optional: follows the hand position of /v1/kinematics")]
        public Transform hand;
        [Tooltip("The band's stiffness [N/m]")]
        public float bandStiffness = 100f;
        [Tooltip("Joint angles J1..J4 [rad], from the exoskeleton's encoders")]
        public double[] jointAngles = { 0.7, 0.26, 0.78, 0.17 };

        [Header("Intended motion (rendering session)")]
        [Tooltip("Send the hand's intended velocity and acceleration each frame (set them from the exercise's nominal "
                 + "motion): the service feeds the arm's dynamics of that motion forward; without them it feeds none "
                 + "(6.9 % RMS of the band's swing at 0.3 m/s in the service's simulation against 1.4 %)")]
        public bool sendIntendedMotion = false;
        [Tooltip("The hand's intended velocity [m/s], world axes (into robotBase's axes and scale, as the anchor; sent in rendering sessions only)")]
        public Vector3 intendedHandVelocity;
        [Tooltip("The hand's intended acceleration [m/s^2], world axes")]
        public Vector3 intendedHandAcceleration;

        [Header("Command (read by the valve controller)")]
        public double[] pressureA = new double[4];     // kPa
        public double[] pressureB = new double[4];     // kPa
        public CommandKind command;
        public ConnectionState connection;
        public string status = "not started";

        ExoserveClient client;
        PlanSession planner;
        PlanPacer pacer;
        PlanVisuals visuals;
        InFlight<KinematicsResponse> kinematics;
        CancellationTokenSource lifetime;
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
        string fault;
        readonly PlanDrawing gizmo = new PlanDrawing();  // the Editor's Gizmos, with or without PlanVisuals

        /// <summary>The session (state, answer age, counters); null before Start or when the
        /// settings have problems.</summary>
        public PlanSession Planner { get { return planner; } }

        /// <summary>The runtime drawing; null when settings.drawAtRuntime is off.</summary>
        public PlanVisuals Visuals { get { return visuals; } }

        /// <summary>Why the component does not plan (missing or wrong settings), or null.</summary>
        public string SettingsError { get; private set; }

        void Start()
        {
            for (int i = 0; i < 4; i++) pressureA[i] = pressureB[i] = 0;
            if (settings == null)
            {
                SettingsError = "ExoserveHaptics needs an ExoserveSettings asset (Assets > Create > Exoserve > Settings)";
            }
            else
            {
                var problems = settings.Problems();
                if (problems.Count > 0) SettingsError = "ExoserveSettings '" + settings.name + "': " + string.Join("; ", problems.ToArray());
            }
            if (SettingsError != null)
            {
                status = "not planning: " + SettingsError;
                Debug.LogError("exoserve: " + status);
                return;
            }
            for (int i = 0; i < 4; i++) pressureA[i] = pressureB[i] = settings.session.SafePressure;
            lifetime = new CancellationTokenSource();
            client = settings.CreateClient();
            planner = new PlanSession(client, settings.session, Debug.LogWarning);
            pacer = new PlanPacer(settings.planRateHz);
            kinematics = new InFlight<KinematicsResponse>(() => Time.realtimeSinceStartup);
            if (settings.drawAtRuntime) visuals = new PlanVisuals(robotBase, settings.bandMaterial, settings.ellipsoidMaterial);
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
                request.Arm = settings.arm;
                request.Objective = settings.objective;
                var band = (BandTarget)request.Target;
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
                double now = Time.realtimeSinceStartup;
                int sent = planner.Sent;
                planner.Tick(pacer.Due(now) ? request : null);  // null: collect and age, send nothing
                if (planner.Sent != sent) pacer.Sent(now);
                FollowHand();
                fault = null;
            }
            catch (Exception e)
            {
                fault = e.Message;
                planner.Fault(e);
            }
            if (pressureA == null || pressureA.Length != 4) pressureA = new double[4];
            if (pressureB == null || pressureB.Length != 4) pressureB = new double[4];
            command = planner.ReadCommand(pressureA, pressureB);
            connection = planner.State;
            status = Describe();
            Draw();
            // Send pressureA / pressureB to the valve controller here (or read them from there).
        }

        void Draw()
        {
            gizmo.Update(command, planner.CommandPlan, settings.ellipsoidSize);
            if (visuals == null) return;
            if (robotBase == null || anchor == null)
            {
                visuals.Hide();
                return;
            }
            var handAt = hand != null ? hand.position : robotBase.position;
            visuals.Update(robotBase, command, planner.CommandPlan, handAt, anchor.position,
                           robotBase.InverseTransformPoint(handAt), settings.ellipsoidSize);
        }

        string Describe()
        {
            var followed = planner.CommandPlan;
            string plan = followed == null ? "no plan" : ContractEnumConverter.Wire(followed.Status);
            switch (command)
            {
                case CommandKind.Plan: return plan;
                case CommandKind.Ramp: return "ramping to the plan (" + plan + ")";
                case CommandKind.Slewing: return "slewing to the plan at " + planner.MaxRate + " kPa/s (" + plan + ")";
                case CommandKind.Hold: return "stale: holding the last plan";
                default:
                    return "safe: ramping to " + settings.session.SafePressure + " kPa"
                           + (fault != null ? " (this script failed: " + fault + ")" : "");
            }
        }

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
            if (hand == null) return;
            bool moved = kinematics.Value == null;
            for (int i = 0; i < 4; i++) moved |= jointAngles[i] != kinematicsSent[i];
            if (!moved || planner.State == ConnectionState.Disconnected) return;
            Array.Copy(jointAngles, kinematicsRequest.Q, 4);
            Array.Copy(jointAngles, kinematicsSent, 4);
            kinematicsRequest.Arm = settings.arm;
            var token = lifetime.Token;
            kinematics.TryStart(() => client.KinematicsAsync(kinematicsRequest, token));
        }

        void OnDisable()
        {
            if (visuals != null) visuals.Hide();  // the session ages to Safe on its own
        }

        void OnDrawGizmos()
        {
            // The Editor's view (Scene view, or Game view with Gizmos on); builds draw PlanVisuals.
            if (robotBase == null || anchor == null) return;
            var handAt = hand != null ? hand.position : robotBase.position;
            Gizmos.matrix = Matrix4x4.identity;
            Gizmos.color = command == CommandKind.Plan ? Color.yellow : Color.red;
            Gizmos.DrawLine(handAt, anchor.position);
            if (!gizmo.EllipsoidVisible) return;
            var r = gizmo.Rotation;
            var s = gizmo.SemiAxes;
            Gizmos.matrix = robotBase.localToWorldMatrix * Matrix4x4.TRS(
                robotBase.InverseTransformPoint(handAt), new Quaternion((float)r[0], (float)r[1], (float)r[2], (float)r[3]),
                new Vector3((float)s[0], (float)s[1], (float)s[2]));
            Gizmos.color = Color.cyan;
            Gizmos.DrawWireSphere(Vector3.zero, 1f);
            Gizmos.matrix = Matrix4x4.identity;
        }

        void OnDestroy()
        {
            if (lifetime != null) lifetime.Cancel();
            if (planner != null) planner.Dispose();
            if (client != null) client.Dispose();
            if (visuals != null) visuals.Dispose();
        }
    }
}
#endif
