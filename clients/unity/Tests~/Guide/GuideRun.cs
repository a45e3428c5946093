// The Unity package's robot-in-charge mode (Runtime/GuidedExercise.cs) against a live service:
// plans the gymnastics exercise, (40, 15, 45, 10) deg to (65, 20, 65, 20) deg and back by
// minimum jerk in LEG s per leg at 90 Hz, 100 N/m along DIRECTION (robot frame), with the
// wearer profile WEARER, once, and plays it: prints one JSON object with the plan's size, the
// commands it plays at every 1/90 s (CommandAt), the statuses, and what a refused request (two
// points) throws. tests/test_guidance.py compares the commands with the in-process plan.
//
// Usage: mono guide.exe http://127.0.0.1:PORT LEG WEARER DX DY DZ
using System;
using System.Collections.Generic;
using System.Globalization;
using Exoserve;
using Newtonsoft.Json;

static class GuideRun
{
    static double Arg(string s) { return double.Parse(s, CultureInfo.InvariantCulture); }

    static int Main(string[] args)
    {
        string url = args[0], wearer = args[2];
        double leg = Arg(args[1]);
        var direction = new[] { Arg(args[3]), Arg(args[4]), Arg(args[5]) };
        double deg = Math.PI / 180;
        var from = new[] { 40 * deg, 15 * deg, 45 * deg, 10 * deg };
        var to = new[] { 65 * deg, 20 * deg, 65 * deg, 20 * deg };
        var t = new List<double>();
        var q = new List<double[]>();
        GuidedExercise.MinimumJerk(from, to, leg, 90.0, true, 0.25, t, q);
        var target = new DirectionTarget { Direction = direction, Stiffness = 100.0 };
        using (var client = new ExoserveClient(url, null, 120.0))
        {
            var request = GuidedExercise.Request(t, q, target, Arm.Right, Frame.Robot, wearer, true, 10000.0);
            var exercise = GuidedExercise.PlanAsync(client, request).GetAwaiter().GetResult();
            var played = new List<double[]>();
            var statuses = new Dictionary<string, int>();
            var a = new double[4];
            var b = new double[4];
            for (int k = 0; k < t.Count; k++)  // the frames a player at 90 Hz would read
            {
                double now = k / 90.0;
                exercise.CommandAt(now, a, b);
                var row = new double[8];
                Array.Copy(a, 0, row, 0, 4);
                Array.Copy(b, 0, row, 4, 4);
                played.Add(row);
                string status = exercise.StatusAt(now);
                statuses[status] = statuses.ContainsKey(status) ? statuses[status] + 1 : 1;
            }
            string refused = "none";
            try
            {
                var few = GuidedExercise.Request(t.GetRange(0, 2), q.GetRange(0, 2), target, Arm.Right, Frame.Robot);
                GuidedExercise.PlanAsync(client, few).GetAwaiter().GetResult();
            }
            catch (ExoserveException e)
            {
                refused = e.Message;
            }
            Console.WriteLine(JsonConvert.SerializeObject(new Dictionary<string, object>
            {
                { "count", exercise.Count }, { "duration", exercise.Duration },
                { "clipped", exercise.ClippedCommands }, { "times", t }, { "played", played },
                { "statuses", statuses }, { "refused", refused },
            }));
        }
        return 0;
    }
}
