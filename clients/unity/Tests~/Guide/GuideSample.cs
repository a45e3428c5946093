// The sample's robot-in-charge MonoBehaviour (Samples~/RubberBand/GuidedExerciseHand.cs), built
// against Tests~/UnityStub, driven frame by frame against a live service as Unity would (Start,
// then Update about every 11 ms): it waits for the plan, ramps to the exercise's first command
// and plays the exercise. Prints one JSON object: the status and the command at each frame from
// the first "guiding" one (FRAMES frames), and whether it turned safe first. Nothing here
// judges a duration: it waits for the status it needs, for at most a generous limit.
//
// Usage: mono guidesample.exe http://127.0.0.1:PORT WEARER LEG FRAMES DX DY DZ
using System;
using System.Collections.Generic;
using System.Globalization;
using System.Reflection;
using System.Threading;
using Exoserve.Samples;
using Newtonsoft.Json;

static class GuideSample
{
    static void Send(object target, string message)
    {
        var method = target.GetType().GetMethod(message, BindingFlags.Instance | BindingFlags.Public | BindingFlags.NonPublic);
        if (method != null) method.Invoke(target, null);
    }

    static double Arg(string s) { return double.Parse(s, CultureInfo.InvariantCulture); }

    static int Main(string[] args)
    {
        var hand = new GuidedExerciseHand
        {
            serviceUrl = args[0], wearer = args[1], legSeconds = Arg(args[2]),
            guidanceDirection = new[] { Arg(args[4]), Arg(args[5]), Arg(args[6]) },
            rampKPaPerSecond = 300.0, loop = false,
        };
        int frames = int.Parse(args[3], CultureInfo.InvariantCulture);
        Send(hand, "Start");
        var seen = new List<string>();
        var played = new List<double[]>();
        var statuses = new List<string>();
        var until = DateTime.UtcNow.AddSeconds(240);
        while (played.Count < frames && DateTime.UtcNow < until)
        {
            Send(hand, "Update");
            string kind = hand.status.Split(':')[0];
            if (seen.Count == 0 || seen[seen.Count - 1] != kind) seen.Add(kind);
            if (kind == "safe") break;
            if (kind == "guiding")
            {
                var row = new double[8];
                Array.Copy(hand.pressureA, 0, row, 0, 4);
                Array.Copy(hand.pressureB, 0, row, 4, 4);
                played.Add(row);
                statuses.Add(hand.status);
            }
            Thread.Sleep(11);
        }
        Send(hand, "OnDestroy");
        Console.WriteLine(JsonConvert.SerializeObject(new Dictionary<string, object>
        {
            { "phases", seen }, { "played", played }, { "statuses", statuses }, { "last_status", hand.status },
            { "pressure_a", hand.pressureA },
        }));
        return 0;
    }
}
