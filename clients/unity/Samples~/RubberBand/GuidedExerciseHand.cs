// Sample: robot in charge. The service plans a guided exercise offline (mode "guide" of
// /v1/plan/trajectory: the gymnastics path, start to end and back by minimum jerk, with the
// guidance stiffness around each point and the wearer's arm in the model) and this script plays
// it: each frame it commands the plan's pressures for that time into the exercise (PressureA /
// PressureB below, which a valve controller reads). Nothing is planned while it plays
// (Runtime/GuidedExercise.cs). Before the plan arrives, and after a failure, the command is
// the safe pressure; it ramps from there to the exercise's first command at rampKPaPerSecond
// before the exercise starts, so the valves start where the plan expects them.
#if UNITY_5_3_OR_NEWER
using System;
using System.Collections.Generic;
using System.Threading;
using UnityEngine;

namespace Exoserve.Samples
{
    public class GuidedExerciseHand : MonoBehaviour
    {
        [Header("Service")]
        public string serviceUrl = "http://127.0.0.1:8000";
        public string apiKey = "";
        [Tooltip("A wearer profile of the service's parameter file (e.g. male_75kg); empty: its default")]
        public string wearer = "male_75kg";
        public Arm arm = Arm.Right;

        [Header("Exercise")]
        [Tooltip("Start posture J1..J4 [deg]")]
        public double[] fromDeg = { 40, 15, 45, 10 };
        [Tooltip("End posture J1..J4 [deg]")]
        public double[] toDeg = { 65, 20, 65, 20 };
        [Tooltip("Seconds per leg (start to end, end to start)")]
        public double legSeconds = 2.0;
        [Tooltip("Still time before and after [s]")]
        public double pauseSeconds = 0.25;
        [Tooltip("Points per second of the plan (the service's frame rate suits it)")]
        public double pointsPerSecond = 90.0;
        [Tooltip("Guidance stiffness [N/m] along guidanceDirection")]
        public double guidanceStiffness = 100.0;
        [Tooltip("Direction of the guidance stiffness, robot frame (x forward, y left, z up)")]
        public double[] guidanceDirection = { -0.013, 0.142, 0.990 };
        public bool loop = true;
        [Tooltip("Gentle ramp from the safe pressure to the exercise's first command [kPa/s]")]
        public double rampKPaPerSecond = 300.0;
        public double safePressure = 0.0;   // kPa

        [Header("Command (read by the valve controller)")]
        public double[] pressureA = new double[4];     // kPa
        public double[] pressureB = new double[4];     // kPa
        public string status = "not started";

        ExoserveClient client;
        CancellationTokenSource lifetime;
        GuidedExercise exercise;
        string failure;
        double startedAt = -1, lastFrame = -1;
        readonly double[] targetA = new double[4], targetB = new double[4];
        double ramp = 300.0, safe;  // rampKPaPerSecond and safePressure as Start checked them

        void Start()
        {
            lifetime = new CancellationTokenSource();
            // A ramp that is not a finite rate > 0 would never arrive (0) or run away (< 0).
            if (!(rampKPaPerSecond > 0) || double.IsInfinity(rampKPaPerSecond))
                failure = "rampKPaPerSecond must be a finite rate > 0 kPa/s (got " + rampKPaPerSecond + ")";
            if (!(safePressure >= 0) || double.IsInfinity(safePressure))
            {
                failure = "safePressure must be a finite pressure >= 0 kPa (got " + safePressure + ")";
                safePressure = 0.0;
            }
            ramp = failure == null ? rampKPaPerSecond : 300.0;  // read once: an inspector edit changes nothing
            safe = safePressure;
            for (int i = 0; i < 4; i++) pressureA[i] = pressureB[i] = safe;
            if (failure != null) return;
            try
            {
                client = new ExoserveClient(serviceUrl, string.IsNullOrEmpty(apiKey) ? null : apiKey, 60.0);
            }
            catch (ArgumentException e)  // the URL or the key: what to fix
            {
                failure = "settings refused: " + e.Message;
                return;
            }
            PlanExercise();
        }

        async void PlanExercise()
        {
            try
            {
                var t = new List<double>();
                var q = new List<double[]>();
                GuidedExercise.MinimumJerk(Radians(fromDeg), Radians(toDeg), legSeconds, pointsPerSecond, true,
                                           pauseSeconds, t, q);
                var target = new DirectionTarget { Direction = guidanceDirection, Stiffness = guidanceStiffness };
                var request = GuidedExercise.Request(t, q, target, arm, Frame.Robot,
                                                     string.IsNullOrEmpty(wearer) ? null : wearer, true, 10000.0);
                status = "planning " + t.Count + " points";
                exercise = await GuidedExercise.PlanAsync(client, request, lifetime.Token);
            }
            catch (Exception e)
            {
                failure = e.Message;  // the command stays safe; the status says why
            }
        }

        static double[] Radians(double[] deg)
        {
            if (deg == null || deg.Length != 4) throw new InvalidOperationException("a posture needs 4 angles (deg)");
            var r = new double[4];
            for (int i = 0; i < 4; i++) r[i] = deg[i] * Math.PI / 180.0;
            return r;
        }

        void Update()
        {
            double now = Time.realtimeSinceStartup, dt = lastFrame < 0 ? 0 : now - lastFrame;
            lastFrame = now;
            if (failure != null)
            {
                // Down to the safe pressure at the ramp's rate (the default rate if it is the
                // setting that failed), never in a step.
                for (int i = 0; i < 4; i++) targetA[i] = targetB[i] = safe;
                Approach(pressureA, targetA, ramp * dt);
                Approach(pressureB, targetB, ramp * dt);
                status = "safe: " + failure;
                return;
            }
            if (exercise == null) return;
            if (startedAt < 0)  // ramp to the first command, then start
            {
                exercise.CommandAt(0.0, targetA, targetB);
                bool there = Approach(pressureA, targetA, ramp * dt) & Approach(pressureB, targetB, ramp * dt);
                status = "ramping to the exercise's start";
                if (there) startedAt = now;
                return;
            }
            double t = now - startedAt;
            if (t > exercise.Duration && loop)
            {
                // Again from the start, ramped to (an exercise that ends elsewhere does not step).
                startedAt = -1;
                return;
            }
            exercise.CommandAt(t, pressureA, pressureB);
            status = "guiding: " + t.ToString("0.00") + " / " + exercise.Duration.ToString("0.00") + " s, plan "
                     + exercise.StatusAt(t);
            // Send pressureA / pressureB to the valve controller here.
        }

        /// <summary>Move p toward target by at most step [kPa]; whether it is there.</summary>
        static bool Approach(double[] p, double[] target, double step)
        {
            if (!(step >= 0) || double.IsInfinity(step)) step = 0.0;  // never a step, never backwards
            bool there = true;
            for (int i = 0; i < p.Length; i++)
            {
                double d = target[i] - p[i];
                if (Math.Abs(d) > step) { p[i] += Math.Sign(d) * step; there = false; }
                else p[i] = target[i];
            }
            return there;
        }

        void OnGUI()
        {
            GUI.Label(new Rect(10, 130, 640, 40), "guided exercise: " + status);
        }

        void OnDestroy()
        {
            if (lifetime != null) lifetime.Cancel();
            if (client != null) client.Dispose();
        }
    }
}
#endif
