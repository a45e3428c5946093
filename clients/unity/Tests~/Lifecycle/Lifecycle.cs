// Drives the RubberBand sample the way Unity would (Start, then Update / OnGUI / OnDrawGizmos
// each frame, OnDestroy at the end) against a live service, compiled against Tests~/UnityStub.
// tests/test_clients.py starts this before the service, then stops (SIGSTOP: a forced timeout),
// kills and restarts the service, reading the events printed here.
// Usage: mono lifecycle.exe http://127.0.0.1:PORT [http]; "quit" on stdin ends the run; "http"
// plans over HTTP instead of the stream (what WebGL builds do).
// Output: one JSON object per line: {"event": "change", ...} whenever the link state or the
// command kind changes, then {"event": "summary", ...}.
using System;
using System.Collections.Generic;
using System.Diagnostics;
using UnityEngine.Networking;
using Debug = UnityEngine.Debug;
using System.Reflection;
using System.Threading;
using Exoserve;
using Exoserve.Samples;
using Newtonsoft.Json;
using UnityEngine;

public static class Lifecycle
{
    static readonly Stopwatch Clock = Stopwatch.StartNew();

    static void Emit(Dictionary<string, object> line)
    {
        line["t"] = Math.Round(Clock.Elapsed.TotalSeconds, 3);
        Console.WriteLine(JsonConvert.SerializeObject(line));
        Console.Out.Flush();
    }

    static void Call(object target, string message)
    {
        // Unity calls its messages by name, whatever their access.
        var method = target.GetType().GetMethod(message, BindingFlags.Instance | BindingFlags.Public | BindingFlags.NonPublic);
        method.Invoke(target, null);
    }

    public static int Main(string[] args)
    {
        string url = args.Length > 0 ? args[0] : "http://127.0.0.1:8000";
        bool quit = false;
        var reader = new Thread(() =>
        {
            string line;
            while ((line = Console.In.ReadLine()) != null)
                if (line.Trim() == "quit") break;
            quit = true;
        }) { IsBackground = true };
        reader.Start();

        var robotBase = new Transform
        {
            position = new Vector3(1f, 1.2f, -0.5f),
            rotation = new UnityEngine.Quaternion(0f, 0.3826834f, 0f, 0.9238795f),  // 45 degrees about y
        };
        var anchor = new Transform();
        anchor.position = robotBase.TransformPoint(new Vector3(0.25f, -0.75f, 0.35f));
        var hand = new Transform();
        var sample = new RubberBandHand
        {
            serviceUrl = url,
            robotBase = robotBase,
            anchor = anchor,
            hand = hand,
            bandStiffness = 90f,
            timeoutSeconds = 0.5f,
        };
        sample.session.UseStream = !(args.Length > 1 && args[1] == "http");

        int frames = 0, exceptions = 0, changes = 0;
        double worstFrame = 0, worstSafeRate = 0;
        string lastException = null;
        var last = (ConnectionState?)null;
        var lastCommand = (CommandKind?)null;
        var previous = new double[8];
        double previousT = 0;
        int gizmoChecks = 0, gizmoFailures = 0, planFrames = 0, safeFrames = 0, holdFrames = 0;
        string gizmoWhy = "";
        bool frozen = false;
        var centre0 = new[] { 0.7, 0.26, 0.78, 0.17 };
        try { Call(sample, "Start"); }
        catch (Exception e) { exceptions++; lastException = e.ToString(); }

        while (!quit && Clock.Elapsed.TotalSeconds < 600)
        {
            double t = Clock.Elapsed.TotalSeconds;
            // The encoders: a slow motion of every joint, within the actuation ranges.
            if (!frozen)
                for (int j = 0; j < 4; j++) sample.jointAngles[j] = centre0[j] + 0.05 * Math.Sin(0.7 * t + j);
            var frameStart = Clock.Elapsed.TotalSeconds;
            try
            {
                Call(sample, "Update");
                Call(sample, "OnGUI");
                Gizmos.Calls.Clear();
                Call(sample, "OnDrawGizmos");
            }
            catch (Exception e)
            {
                exceptions++;
                lastException = e.ToString();
            }
            double spent = Clock.Elapsed.TotalSeconds - frameStart;
            worstFrame = Math.Max(worstFrame, spent);
            frames++;
            var session = sample.Planner;
            if (session == null) { Thread.Sleep(10); continue; }
            if (sample.command == CommandKind.Safe && t - previousT > 0 && frames > 1)
            {
                for (int i = 0; i < 4; i++)
                {
                    worstSafeRate = Math.Max(worstSafeRate, Math.Abs(sample.pressureA[i] - previous[i]) / (t - previousT));
                    worstSafeRate = Math.Max(worstSafeRate, Math.Abs(sample.pressureB[i] - previous[4 + i]) / (t - previousT));
                }
            }
            for (int i = 0; i < 4; i++) { previous[i] = sample.pressureA[i]; previous[4 + i] = sample.pressureB[i]; }
            previousT = t;
            if (sample.command == CommandKind.Plan) planFrames++;
            else if (sample.command == CommandKind.Hold) holdFrames++;
            else safeFrames++;

            if (sample.command == CommandKind.Plan && Gizmos.Calls.Contains("sphere"))
            {
                // The drawn ellipsoid is the energy ellipsoid of the plan's K: with M the Gizmo
                // matrix in the robot base's frame, M' K M is a multiple of the identity.
                gizmoChecks++;
                var world = Gizmos.LastSphereMatrix;
                var inv = new UnityEngine.Quaternion(-robotBase.rotation.x, -robotBase.rotation.y, -robotBase.rotation.z, robotBase.rotation.w);
                var m = new double[3, 3];
                for (int j = 0; j < 3; j++)
                {
                    var c = world.GetColumn(j);
                    var local = inv * new Vector3(c.x, c.y, c.z);
                    m[0, j] = local.x; m[1, j] = local.y; m[2, j] = local.z;
                }
                var k = session.LastAnswer.CartesianStiffness;
                var q = new double[3, 3];
                for (int a = 0; a < 3; a++)
                    for (int b = 0; b < 3; b++)
                    {
                        double s = 0;
                        for (int i = 0; i < 3; i++)
                            for (int j = 0; j < 3; j++) s += m[i, a] * k[i][j] * m[j, b];
                        q[a, b] = s;
                    }
                double scale = (q[0, 0] + q[1, 1] + q[2, 2]) / 3, worst = 0;
                for (int a = 0; a < 3; a++)
                    for (int b = 0; b < 3; b++) worst = Math.Max(worst, Math.Abs(q[a, b] / scale - (a == b ? 1 : 0)));
                var centre = world.GetColumn(3);
                var d = new Vector3(centre.x, centre.y, centre.z) - hand.position;
                if (worst > 1e-3 || Math.Sqrt(d.x * d.x + d.y * d.y + d.z * d.z) > 1e-5 || !(scale > 0))
                {
                    gizmoFailures++;
                    gizmoWhy = "M'KM/scale off identity by " + worst + ", centre off by " + d;
                }
            }

            if (last != session.State || lastCommand != sample.command)
            {
                changes++;
                last = session.State;
                lastCommand = sample.command;
                Emit(new Dictionary<string, object>
                {
                    { "event", "change" }, { "state", session.State.ToString() }, { "command", sample.command.ToString() },
                    { "status", sample.status }, { "error", session.LastError }, { "answered", session.Answered },
                    { "connections", session.Connections }, { "warnings", Debug.Warnings.Count },
                });
            }
            Thread.Sleep(10);  // ~ 90 frames per second with the work above
        }

        // Hold still, let the hand settle, and compare it with a kinematics answer of our own.
        frozen = true;
        for (int i = 0; i < 50; i++)
        {
            try { Call(sample, "Update"); } catch (Exception e) { exceptions++; lastException = e.ToString(); }
            Thread.Sleep(10);
        }
        double handError = double.NaN;
        try
        {
            using (var check = new ExoserveClient(url, null, 5.0, new HttpClientTransport()))
            {
                var k = check.KinematicsAsync(new KinematicsRequest { Frame = Exoserve.Frame.Unity, Q = (double[])sample.jointAngles.Clone() }).Result;
                var expected = robotBase.TransformPoint(k.Position.ToVector3());
                var d = expected - hand.position;
                handError = Math.Sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
            }
        }
        catch (Exception e) { lastException = "kinematics check: " + e.Message; }

        var destroyStart = Clock.Elapsed.TotalSeconds;
        try { Call(sample, "OnDestroy"); } catch (Exception e) { exceptions++; lastException = e.ToString(); }
        double destroySeconds = Clock.Elapsed.TotalSeconds - destroyStart;
        try { Call(sample, "Update"); } catch (Exception e) { exceptions++; lastException = "Update after OnDestroy: " + e; }
        Thread.Sleep(1500);  // what was in flight ends; its UnityWebRequests are disposed
        var s2 = sample.Planner;
        Emit(new Dictionary<string, object>
        {
            { "event", "summary" }, { "frames", frames }, { "exceptions", exceptions }, { "last_exception", lastException },
            { "changes", changes }, { "worst_frame_ms", Math.Round(1000 * worstFrame, 3) },
            { "worst_safe_rate", Math.Round(worstSafeRate, 1) }, { "plan_frames", planFrames },
            { "hold_frames", holdFrames }, { "safe_frames", safeFrames },
            { "warnings", Debug.Warnings.Count }, { "warning_lines", Debug.Warnings },
            { "sent", s2.Sent }, { "answered", s2.Answered }, { "connections", s2.Connections },
            { "log_suppressed", s2.Log.Suppressed },
            { "web_requests", UnityWebRequest.Created }, { "web_requests_disposed", UnityWebRequest.Disposed },
            { "gizmo_checks", gizmoChecks }, { "gizmo_failures", gizmoFailures }, { "gizmo_why", gizmoWhy },
            { "uses_stream", s2.UsesStream }, { "hand_error_m", handError }, { "hud", GUI.LastLabel }, { "destroy_ms", Math.Round(1000 * destroySeconds, 3) },
        });
        return 0;
    }
}
