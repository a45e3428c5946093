// Robot in charge: a guided exercise planned offline by the service and played back by time.
// The service plans a timed path of joint angles in mode "guide" of /v1/plan/trajectory
// (docs/api.md): per point the pressures that hold the arm there with the guidance stiffness
// around it, the path's own dynamics fed forward, and the command to send at the point's time,
// leading the valves' lag. GuidedExercise asks for that plan once and then answers, at any time
// into the exercise [s], the command to send (the latest point's at or before that time, held
// until the next point's). Nothing is planned while it plays. Plain C#: no UnityEngine, so the
// checks under Tests~ run it with Mono against a live service.
using System;
using System.Collections.Generic;
using System.Threading;
using System.Threading.Tasks;

namespace Exoserve
{
    public sealed class GuidedExercise
    {
        readonly double[] times;
        readonly List<double[]> commandA, commandB;
        readonly List<PlanResponse> points;

        /// <summary>The exercise of a guided trajectory's answer (mode "guide": its Guide holds
        /// the commands). Throws InvalidOperationException on an answer without commands, or a
        /// truncated one (the service's time limit: plan fewer points).</summary>
        public GuidedExercise(TrajectoryResponse answer)
        {
            if (answer == null) throw new ArgumentNullException("answer");
            if (answer.Guide == null || answer.Guide.T == null || answer.Guide.T.Count == 0)
                throw new InvalidOperationException("the answer has no guide: send the request with Mode = \"guide\"");
            if (answer.Truncated)
                throw new InvalidOperationException("the guided plan was truncated at the service's time limit ("
                                                    + answer.Message + "): plan fewer points");
            times = answer.Guide.T.ToArray();
            commandA = answer.Guide.CommandA;
            commandB = answer.Guide.CommandB;
            points = answer.Points;
            // What is played back must be what was planned: a command per time, 4 finite
            // pressures per side, times finite and increasing (IndexAt's binary search).
            int n = times.Length;
            if (commandA == null || commandB == null || commandA.Count != n || commandB.Count != n)
                throw new InvalidOperationException("the guide has " + n + " times but "
                                                    + (commandA == null ? 0 : commandA.Count) + " and "
                                                    + (commandB == null ? 0 : commandB.Count) + " commands");
            if (points != null && points.Count != n)
                throw new InvalidOperationException("the guide has " + n + " times but " + points.Count + " points");
            for (int i = 0; i < n; i++)
            {
                if (double.IsNaN(times[i]) || double.IsInfinity(times[i]) || (i > 0 && !(times[i] > times[i - 1])))
                    throw new InvalidOperationException("the guide's times must be finite and increasing: t[" + i + "] = "
                                                        + times[i] + " s" + (i > 0 ? " after " + times[i - 1] + " s" : ""));
                foreach (var command in new[] { commandA[i], commandB[i] })
                {
                    if (command == null || command.Length != 4)
                        throw new InvalidOperationException("the guide's command " + i + " has not 4 pressures per side");
                    foreach (double p in command)
                        if (double.IsNaN(p) || double.IsInfinity(p) || p < 0)
                            throw new InvalidOperationException("the guide's command " + i + " has a pressure of " + p + " kPa");
                }
            }
            ClippedCommands = answer.Guide.ClippedCommands;
        }

        /// <summary>Plan the exercise of ``request`` (its Mode set to "guide") with the service.</summary>
        public static async Task<GuidedExercise> PlanAsync(ExoserveClient client, TrajectoryRequest request,
                                                           CancellationToken cancel = default(CancellationToken))
        {
            if (client == null) throw new ArgumentNullException("client");
            if (request == null) throw new ArgumentNullException("request");
            request.Mode = "guide";
            var answer = await client.PlanTrajectoryAsync(request, cancel).ConfigureAwait(false);
            return new GuidedExercise(answer);
        }

        /// <summary>A guided request: joint angles q [rad] at times t [s] (increasing, at least 3),
        /// the guidance stiffness ``target`` around every point (a DirectionTarget or MatrixTarget
        /// in ``frame``), the wearer (a profile name, a Wearer, or null for the service's default).
        /// Offline work: each point may take the service's longest deadline (deadlineMs).</summary>
        public static TrajectoryRequest Request(IList<double> t, IList<double[]> q, Target target,
                                                Arm arm = Arm.Right, Frame frame = Frame.Unity,
                                                object wearer = null, bool valveLead = true,
                                                double? deadlineMs = null)
        {
            if (t == null || q == null) throw new ArgumentNullException(t == null ? "t" : "q");
            if (t.Count != q.Count) throw new ArgumentException("one time per point: t has " + t.Count
                                                                + ", q has " + q.Count);
            var points = new List<TrajectoryPoint>(q.Count);
            for (int i = 0; i < q.Count; i++)
                points.Add(new TrajectoryPoint { Q = q[i], Target = target, T = t[i] });
            return new TrajectoryRequest
            {
                Arm = arm, Frame = frame, Points = points, Mode = "guide", ValveLead = valveLead,
                Wearer = wearer, DeadlineMs = deadlineMs,
            };
        }

        /// <summary>The minimum-jerk move from q0 to q1 [rad] in ``seconds`` there and back again
        /// (``back``), still ``pause`` s before and after, sampled at ``rate`` [Hz]: (times [s],
        /// angles [rad]). q = q0 + (q1 - q0)(10 s^3 - 15 s^4 + 6 s^5), s the leg's share done.</summary>
        public static void MinimumJerk(double[] q0, double[] q1, double seconds, double rate, bool back,
                                       double pause, List<double> t, List<double[]> q)
        {
            if (!(seconds > 0) || !(rate > 0) || !(pause >= 0))
                throw new ArgumentOutOfRangeException("seconds", "seconds and rate must be > 0, pause >= 0");
            double duration = 2 * pause + (back ? 2 : 1) * seconds;
            int n = (int)Math.Round(duration * rate) + 1;
            for (int k = 0; k < n; k++)
            {
                double time = k / rate, u = time - pause;
                double[] from = q0, to = q1;
                if (back && u > seconds) { from = q1; to = q0; u -= seconds; }
                double s = Math.Min(Math.Max(u / seconds, 0.0), 1.0);
                double shape = s * s * s * (10 - 15 * s + 6 * s * s);
                var row = new double[from.Length];
                for (int j = 0; j < row.Length; j++) row[j] = from[j] + (to[j] - from[j]) * shape;
                t.Add(time);
                q.Add(row);
            }
        }

        /// <summary>The exercise's length [s]: the last point's time.</summary>
        public double Duration { get { return times[times.Length - 1]; } }
        public int Count { get { return times.Length; } }
        /// <summary>Commands the service clipped at the supply range (there the valves miss the next
        /// plan a little).</summary>
        public int ClippedCommands { get; private set; }

        /// <summary>The index of the latest point at or before ``t`` [s] (the first before it
        /// starts, the last after it ends).</summary>
        public int IndexAt(double t)
        {
            int i = Array.BinarySearch(times, t + 1e-9);
            if (i < 0) i = ~i - 1;
            return Math.Min(Math.Max(i, 0), times.Length - 1);
        }

        /// <summary>The command [kPa] to send at ``t`` [s] into the exercise, into a and b (4 each).</summary>
        public void CommandAt(double t, double[] a, double[] b)
        {
            if (a == null || a.Length < 4 || b == null || b.Length < 4)
                throw new ArgumentException("CommandAt needs two arrays of 4 pressures");
            if (double.IsNaN(t)) throw new ArgumentOutOfRangeException("t", "the time into the exercise is NaN");
            int i = IndexAt(t);
            Array.Copy(commandA[i], a, 4);
            Array.Copy(commandB[i], b, 4);
        }

        /// <summary>The plan's status at the point that applies at ``t`` [s] (ok, rate_limited, ...).</summary>
        public string StatusAt(double t)
        {
            var p = points[IndexAt(t)];
            return p == null ? "unknown" : p.Status.ToString();
        }
    }
}
