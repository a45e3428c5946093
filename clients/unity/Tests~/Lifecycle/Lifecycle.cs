// Drives the RubberBand sample the way Unity would (Start, then Update / OnGUI / OnDrawGizmos
// each frame, OnDestroy at the end; what is posted to the main thread runs at the start of the
// next frame, as in Unity's player loop) against a live service, compiled against
// Tests~/UnityStub. tests/test_unity_sample.py starts it, stops (SIGSTOP: a forced timeout),
// kills and restarts the service, and sends commands on stdin, reading the events printed here.
// Nothing here measures a duration to judge it: the checks are on what happened, frame by frame.
//
// Usage: mono lifecycle.exe http://127.0.0.1:PORT [http] [dropin] [bad-settings]; "http" plans
// over HTTP instead of the stream (compiled with EXOSERVE_BROWSER_STUB and UNITY_WEBGL, the
// stream is the browser's WebSocket of Tests~/WebGLStream); "dropin" drives ExoserveHaptics (the
// drop-in component, its settings on an ExoserveSettings asset, 30 plans a second at most)
// instead of the sample; "bad-settings" gives it settings SettingsCheck refuses. Every frame the
// runtime drawing (PlanVisuals: the band's LineRenderer, the ellipsoid's sphere) is checked
// against the plan the command follows. Commands on stdin, one a line:
//   quit          end the run (then the hand check, OnDestroy and the summary)
//   bad-angles    jointAngles gets 3 entries, as an inspector edit would leave it
//   good-angles   4 entries again
//   pause         stop calling Update, OnGUI and OnDrawGizmos (a frame loop that stopped
//                 ticking); the command is then read from the session itself every 10 ms
//   resume        call them again
// Output: one JSON object per line:
//   {"event": "change", ...}    whenever the link state or the command kind changes
//   {"event": "warning", ...}   each new warning line (Debug.LogWarning)
//   {"event": "progress", ...}  every 25 frames: the counters
//   {"event": "span", ...}      a plan or connection attempt was still in flight at the end of 3
//                               consecutive frames (once per request): the frame loop did not wait
//   {"event": "backoff", ...}   10 frames passed between two attempts
//   {"event": "summary", ...}   at the end.
using System;
using System.Collections.Concurrent;
using System.Collections.Generic;
using System.Diagnostics;
using System.Reflection;
using System.Threading;
using System.Threading.Tasks;
using Exoserve;
using Exoserve.Samples;
using Newtonsoft.Json;
using Newtonsoft.Json.Linq;
using UnityEngine;
using UnityEngine.Networking;
using Debug = UnityEngine.Debug;

/// <summary>Unity's main-thread SynchronizationContext in miniature: what is posted runs when the
/// frame loop pumps it (once per frame, before Update).</summary>
sealed class FrameContext : SynchronizationContext
{
    readonly ConcurrentQueue<KeyValuePair<SendOrPostCallback, object>> posted =
        new ConcurrentQueue<KeyValuePair<SendOrPostCallback, object>>();

    public override void Post(SendOrPostCallback d, object state)
    {
        posted.Enqueue(new KeyValuePair<SendOrPostCallback, object>(d, state));
    }

    readonly Thread main = Thread.CurrentThread;

    /// <summary>As Unity's: at once on the main thread; from another thread, posted, and the
    /// caller waits until the main thread ran it (Mono's ClientWebSocket cancels through it).
    /// </summary>
    public override void Send(SendOrPostCallback d, object state)
    {
        if (Thread.CurrentThread == main)
        {
            d(state);
            return;
        }
        using (var ran = new ManualResetEventSlim())
        {
            Exception error = null;
            Post(_ =>
            {
                try { d(state); }
                catch (Exception e) { error = e; }
                finally { ran.Set(); }
            }, null);
            ran.Wait();
            if (error != null) throw error;
        }
    }

    public override SynchronizationContext CreateCopy() { return this; }

#if EXOSERVE_BROWSER_STUB
    /// <summary>A WebGL player's browser (Tests~/WebGLStream): its events come between frames.
    /// </summary>
    public static readonly Bridge Browser = new Bridge();
#endif

    public int Pump()
    {
#if EXOSERVE_BROWSER_STUB
        Browser.Pump();
#endif
        int n = 0;
        KeyValuePair<SendOrPostCallback, object> item;
        while (posted.TryDequeue(out item))
        {
            item.Key(item.Value);
            n++;
        }
        return n;
    }
}

/// <summary>The component driven (the sample or the drop-in one), by the names of its fields
/// and properties, as Unity's inspector and messages see them.</summary>
sealed class Driven
{
    readonly object target;
    readonly Type type;

    public Driven(object target)
    {
        this.target = target;
        type = target.GetType();
    }

    object Field(string name) { return type.GetField(name).GetValue(target); }

    public double[] JointAngles
    {
        get { return (double[])Field("jointAngles"); }
        set { type.GetField("jointAngles").SetValue(target, value); }
    }

    public CommandKind Command { get { return (CommandKind)Field("command"); } }
    public double[] PressureA { get { return (double[])Field("pressureA"); } }
    public double[] PressureB { get { return (double[])Field("pressureB"); } }
    public string Status { get { return (string)Field("status"); } }
    public PlanSession Planner { get { return (PlanSession)type.GetProperty("Planner").GetValue(target, null); } }
    public PlanVisuals Visuals { get { return (PlanVisuals)type.GetProperty("Visuals").GetValue(target, null); } }

    /// <summary>The sample's intended motion (RubberBandHand's sendIntendedMotion and
    /// intendedHandAcceleration [m/s^2], world axes) switched on.</summary>
    public void SendIntent(Vector3 acceleration)
    {
        type.GetField("sendIntendedMotion").SetValue(target, true);
        type.GetField("intendedHandAcceleration").SetValue(target, acceleration);
    }
}

public static class Lifecycle
{
    static readonly Stopwatch Clock = Stopwatch.StartNew();
    static double Now { get { return Clock.Elapsed.TotalSeconds; } }

    static void Emit(Dictionary<string, object> line)
    {
        line["t"] = Math.Round(Now, 3);  // for a reader of the log; no check uses it
        Console.WriteLine(JsonConvert.SerializeObject(line));
        Console.Out.Flush();
    }

    static void Call(object target, string message)
    {
        // Unity calls its messages by name, whatever their access, when the component has them.
        var method = target.GetType().GetMethod(message, BindingFlags.Instance | BindingFlags.Public | BindingFlags.NonPublic);
        if (method != null) method.Invoke(target, null);
    }

    /// <summary>Null when the unit sphere of radius <paramref name="radius"/> drawn under
    /// <paramref name="world"/> is the energy ellipsoid of K at <paramref name="hand"/>: with M
    /// the matrix in the robot base's frame, M' K M is a multiple of the identity. Else why not.
    /// </summary>
    static string EllipsoidError(Matrix4x4 world, double radius, Transform robotBase, double[][] k, Vector3 hand)
    {
        var inv = new UnityEngine.Quaternion(-robotBase.rotation.x, -robotBase.rotation.y, -robotBase.rotation.z, robotBase.rotation.w);
        var m = new double[3, 3];
        for (int j = 0; j < 3; j++)
        {
            var c = world.GetColumn(j);
            var local = inv * new Vector3(c.x, c.y, c.z);
            m[0, j] = local.x * radius; m[1, j] = local.y * radius; m[2, j] = local.z * radius;
        }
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
        var d = new Vector3(centre.x, centre.y, centre.z) - hand;
        if (worst > 1e-3 || Math.Sqrt(d.x * d.x + d.y * d.y + d.z * d.z) > 1e-5 || !(scale > 0))
            return "M'KM/scale off identity by " + worst + ", centre off by " + d;
        return null;
    }

    static double Distance(Vector3 a, Vector3 b)
    {
        var d = a - b;
        return Math.Sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
    }

    static double MaxDiff(double[] a, double[] b)
    {
        double d = 0;
        for (int i = 0; i < 8; i++) d = Math.Max(d, Math.Abs(a[i] - b[i]));
        return d;
    }

    static double[] Eight(double[] a, double[] b)
    {
        var r = new double[8];
        Array.Copy(a, r, 4);
        Array.Copy(b, 0, r, 4, 4);
        return r;
    }

    static double[] PressuresOf(PlanResponse answer)
    {
        if (answer == null || answer.PressureA == null || answer.PressureB == null
            || answer.PressureA.Length != 4 || answer.PressureB.Length != 4)
            return null;
        return Eight(answer.PressureA, answer.PressureB);
    }

    /// <summary>The hand position the service gives for q, in world space: asked with a plain
    /// HttpClient (not the package), off the main thread.</summary>
    static Vector3 ExpectedHand(string url, Transform robotBase, double[] q)
    {
        using (var http = new System.Net.Http.HttpClient { Timeout = TimeSpan.FromSeconds(10) })
        {
            var body = JsonConvert.SerializeObject(new Dictionary<string, object> { { "frame", "unity" }, { "q", q } });
            var text = Task.Run(async () =>
            {
                var content = new System.Net.Http.StringContent(body, System.Text.Encoding.UTF8, "application/json");
                var response = await http.PostAsync(url + "/v1/kinematics", content).ConfigureAwait(false);
                return await response.Content.ReadAsStringAsync().ConfigureAwait(false);
            }).Result;
            var p = JObject.Parse(text)["position"].ToObject<double[]>();
            return robotBase.TransformPoint(p.ToVector3());
        }
    }

    public static int Main(string[] args)
    {
        string url = args.Length > 0 ? args[0] : "http://127.0.0.1:8000";
        var commands = new ConcurrentQueue<string>();
        var reader = new Thread(() =>
        {
            string line;
            while ((line = Console.In.ReadLine()) != null)
            {
                commands.Enqueue(line.Trim());
                if (line.Trim() == "quit") return;
            }
            commands.Enqueue("quit");
        }) { IsBackground = true };
        reader.Start();
        var context = new FrameContext();
        SynchronizationContext.SetSynchronizationContext(context);

        var robotBase = new Transform
        {
            position = new Vector3(1f, 1.2f, -0.5f),
            rotation = new UnityEngine.Quaternion(0f, 0.3826834f, 0f, 0.9238795f),  // 45 degrees about y
        };
        var anchor = new Transform();
        anchor.position = robotBase.TransformPoint(new Vector3(0.25f, -0.75f, 0.35f));
        var hand = new Transform();
        bool overHttp = Array.IndexOf(args, "http", 1) > 0;
        bool dropIn = Array.IndexOf(args, "dropin", 1) > 0;
        MonoBehaviour component;
        SessionOptions options;
        if (dropIn)
        {
            var settings = ScriptableObject.CreateInstance<ExoserveSettings>();
            settings.serviceUrl = url;
            settings.timeoutSeconds = 1.0f;
            settings.planRateHz = Array.IndexOf(args, "bad-settings", 1) > 0 ? 2f : 30f;
            settings.session.UseStream = !overHttp;
            component = new ExoserveHaptics
            {
                settings = settings, robotBase = robotBase, anchor = anchor, hand = hand, bandStiffness = 90f,
            };
            options = settings.session;
        }
        else
        {
            var rubberBand = new RubberBandHand
            {
                serviceUrl = url,
                robotBase = robotBase,
                anchor = anchor,
                hand = hand,
                bandStiffness = 90f,
                // Long enough that a request to a stopped service stays in flight over many frames
                // (the span events), short enough that the test runs quickly.
                timeoutSeconds = 1.0f,
            };
            rubberBand.session.UseStream = !overHttp;
            component = rubberBand;
            options = rubberBand.session;
        }
        var sample = new Driven(component);
        double rate = options.SafeRampKPaPerSecond;

        int frames = 0, exceptions = 0, changes = 0, warningsSeen = 0, errorsSeen = 0;
        string lastException = null;
        var last = (ConnectionState?)null;
        var lastCommand = (CommandKind?)null;
        bool paused = false, frozen = false, quit = false;
        bool intentAsked = false, intentSeen = false;  // "intent": the intended motion sent, fed forward
        long ticksAtPause = 0;
        int updatesWhilePaused = 0;
        var centre0 = new[] { 0.7, 0.26, 0.78, 0.17 };

        // The ramp oracle (see Check below) and its counters.
        double[] prevP = null;
        CommandKind prevKind = CommandKind.Safe;
        double prevT0 = 0;
        double worstRampExcess = double.NegativeInfinity;
        int rampChecks = 0, rampUpFrames = 0, rampDownFrames = 0, planMismatches = 0;
        int planFrames = 0, holdFrames = 0, safeFrames = 0, rampFrames = 0, slewingFrames = 0;
        int zeroPrevious = 0, streamSendsWithoutT = 0;
        // What went out: `previous` on the first message of each stream, checked against the command.
        int firstMessages = 0, firstWithPrevious = 0, laterWithPrevious = 0, sentWithPrevious = 0, sendsSeen = 0;
        double worstPreviousExcess = double.NegativeInfinity;
        int lastSent = 0, connectionOfLastSend = -1;
        // The frame loop never waits: requests in flight across frame ends, attempts apart.
        int span = 0, longestSpan = 0, attemptsSeen = 0, framesSinceAttempt = 0, widestGap = 0;
        bool wasWaiting = false, backoffEmitted = false;
        long waitingKey = -1;
        int gizmoChecks = 0, gizmoFailures = 0;
        string gizmoWhy = "", hudConnected = null;
        // The runtime drawing: the band from the hand to the anchor, the ellipsoid of the plan.
        int visualChecks = 0, visualFailures = 0, ellipsoidChecks = 0, hiddenWhenSafe = 0;
        string visualWhy = "";

        try { Call(component, "Start"); }
        catch (Exception e) { exceptions++; lastException = e.ToString(); }

        while (!quit)
        {
            string command;
            while (commands.TryDequeue(out command))
            {
                switch (command)
                {
                    case "quit": quit = true; break;
                    case "bad-angles": sample.JointAngles = new[] { 0.7, 0.26, 0.78 }; break;
                    case "good-angles": sample.JointAngles = (double[])centre0.Clone(); break;
                    case "pause":
                        paused = true;
                        ticksAtPause = sample.Planner.Ticks;
                        break;
                    case "resume": paused = false; break;
                    case "intent":
                        sample.SendIntent(new Vector3(1.5f, 0f, 0f));  // world x: robotBase's (x + z) / sqrt 2
                        intentAsked = true;
                        break;
                }
            }
            if (quit) break;
            var session = sample.Planner;
            if (session == null)  // Start failed or refused the settings: frames without a session
            {
                try
                {
                    context.Pump();
                    Call(component, "Update");
                }
                catch (Exception e) { exceptions++; lastException = e.ToString(); }
                frames++;
                lock (Debug.Errors)
                {
                    for (; errorsSeen < Debug.Errors.Count; errorsSeen++)
                        Emit(new Dictionary<string, object> { { "event", "error" }, { "line", Debug.Errors[errorsSeen] } });
                }
                Thread.Sleep(10);
                continue;
            }
            double t0, t1;
            CommandKind kind;
            var pa = new double[4];
            var pb = new double[4];
            if (!paused)
            {
                double t = Now;
                // The encoders: a slow motion of every joint, within the actuation ranges.
                var angles = sample.JointAngles;
                if (!frozen && angles != null && angles.Length == 4)
                    for (int j = 0; j < 4; j++) angles[j] = centre0[j] + 0.05 * Math.Sin(0.7 * t + j);
                t0 = Now;
                try
                {
                    context.Pump();
                    Call(component, "Update");
                    Call(component, "OnGUI");
                    Gizmos.Calls.Clear();
                    Call(component, "OnDrawGizmos");
                }
                catch (Exception e)
                {
                    exceptions++;
                    lastException = e.ToString();
                }
                t1 = Now;
                kind = sample.Command;
                Array.Copy(sample.PressureA, pa, 4);
                Array.Copy(sample.PressureB, pb, 4);
                // The intended motion went out and came back fed forward (the answer's render part).
                var rendered = session.LastAnswer as StreamAnswer;
                string sentJson = session.LastSentJson ?? "";
                if (intentAsked && !intentSeen && sentJson.Contains("\"hand_acceleration\"") && rendered != null
                    && rendered.Render != null && rendered.Render.FeedforwardTorque != null
                    && Array.Exists(rendered.Render.FeedforwardTorque, x => x != 0.0))
                {
                    intentSeen = true;
                    Emit(new Dictionary<string, object>
                    {
                        { "event", "intent" }, { "sent", sentJson }, { "feedforward_torque", rendered.Render.FeedforwardTorque },
                    });
                }
            }
            else
            {
                context.Pump();
                t0 = Now;
                kind = session.ReadCommand(pa, pb);
                t1 = Now;
                if (session.Ticks != ticksAtPause) updatesWhilePaused++;
            }
            frames++;
            var p = Eight(pa, pb);
            var followed = session.CommandPlan;
            var followedP = PressuresOf(followed);

            // The slew oracle. Between two samples no bundle moves by more than MaxRate * dt
            // from where it was, in any command kind (Plan included: a new plan further away is
            // slewed to), and in Safe by no more than the gentle ramp's rate * dt. Bounds use the
            // frame's outer times: the session reads its own clock inside them.
            double maxRate = session.MaxRate;
            if (prevP != null)
            {
                double dtOuter = t1 - prevT0;
                double fromPrev = MaxDiff(p, prevP);
                double excess = maxRate > 0 ? fromPrev - (maxRate * dtOuter + 1e-6) : (fromPrev > 0 ? fromPrev : -1);
                if (kind == CommandKind.Safe && prevKind == CommandKind.Safe)
                    excess = Math.Max(excess, fromPrev - (Math.Min(rate, maxRate > 0 ? maxRate : rate) * dtOuter + 1e-6));
                worstRampExcess = Math.Max(worstRampExcess, excess);
                rampChecks++;
                bool up = false, down = false;
                for (int i = 0; i < 8; i++)
                {
                    up |= p[i] > prevP[i];
                    down |= p[i] < prevP[i];
                }
                if (kind == CommandKind.Ramp && up) rampUpFrames++;
                if (kind == CommandKind.Safe && down) rampDownFrames++;
            }
            if (kind == CommandKind.Plan && (followedP == null || MaxDiff(p, followedP) != 0)) planMismatches++;
            prevP = p;
            prevKind = kind;
            prevT0 = t0;
            switch (kind)
            {
                case CommandKind.Plan: planFrames++; break;
                case CommandKind.Hold: holdFrames++; break;
                case CommandKind.Ramp: rampFrames++; break;
                case CommandKind.Slewing: slewingFrames++; break;
                default: safeFrames++; break;
            }

            // What went out this frame: a smooth request carries the command as `previous` on
            // the first message of each stream (every message over HTTP), equal to the command
            // of this frame up to the ramp between the send and the read.
            if (!paused && session.Sent != lastSent && session.LastSentJson != null)
            {
                lastSent = session.Sent;
                var sent = JObject.Parse(session.LastSentJson);
                var previous = sent["previous"] as JObject;
                sendsSeen++;
                if (previous != null)
                {
                    sentWithPrevious++;
                    var prevSent = Eight(previous["pressure_a"].ToObject<double[]>(), previous["pressure_b"].ToObject<double[]>());
                    worstPreviousExcess = Math.Max(worstPreviousExcess, MaxDiff(prevSent, p) - ((maxRate > 0 ? maxRate : rate) * (t1 - t0) + 1e-6));
                    if (Max(prevSent) == 0) zeroPrevious++;
                }
                if (session.UsesStream)
                {
                    if (sent["t"] == null) streamSendsWithoutT++;
                    if (session.Connections != connectionOfLastSend)
                    {
                        firstMessages++;
                        if (previous != null) firstWithPrevious++;
                        connectionOfLastSend = session.Connections;
                    }
                    else if (previous != null) laterWithPrevious++;
                }
            }

            // The frame loop did not wait on the network: the same request (by its number) was
            // still in flight at the end of consecutive frames.
            long key = session.Sent * 100000L + session.ConnectAttempts;
            bool waiting = session.Waiting;
            span = waiting ? (wasWaiting && key == waitingKey ? span + 1 : 1) : 0;
            wasWaiting = waiting;
            waitingKey = key;
            longestSpan = Math.Max(longestSpan, span);
            if (span == 3)
                Emit(new Dictionary<string, object>
                {
                    { "event", "span" }, { "frames", span }, { "sent", session.Sent }, { "connect_attempts", session.ConnectAttempts },
                });
            int attempts = session.Sent + session.ConnectAttempts;
            if (attempts != attemptsSeen)
            {
                if (attemptsSeen > 0) widestGap = Math.Max(widestGap, framesSinceAttempt);
                attemptsSeen = attempts;
                framesSinceAttempt = 0;
                if (widestGap >= 10 && !backoffEmitted)
                {
                    backoffEmitted = true;
                    Emit(new Dictionary<string, object> { { "event", "backoff" }, { "frames_between", widestGap }, { "attempts", attempts } });
                }
            }
            else framesSinceAttempt++;

            if (!paused && kind == CommandKind.Plan && Gizmos.Calls.Contains("sphere") && followed != null)
            {
                // The drawn ellipsoid is the energy ellipsoid of the plan's K: with M the Gizmo
                // matrix in the robot base's frame, M' K M is a multiple of the identity.
                gizmoChecks++;
                var why = EllipsoidError(Gizmos.LastSphereMatrix, 1.0, robotBase, followed.CartesianStiffness, hand.position);
                if (why != null)
                {
                    gizmoFailures++;
                    gizmoWhy = why;
                }
            }
            var visuals = sample.Visuals;
            if (!paused && visuals != null)
            {
                // What a build and a headset show: the band's two ends are the hand and the
                // anchor, yellow only while the command is Plan; the sphere mesh (radius 0.5),
                // a child of the robot base, is the plan's energy ellipsoid; nothing when Safe.
                visualChecks++;
                var line = visuals.Band;
                string why = null;
                if (!line.gameObject.activeSelf || line.positionCount != 2
                    || Distance(line.GetPosition(0), hand.position) > 1e-6 || Distance(line.GetPosition(1), anchor.position) > 1e-6)
                    why = "the band is not from the hand to the anchor";
                else if ((kind == CommandKind.Plan) != (line.startColor.g > 0.5f && line.startColor.r > 0.5f))
                    why = "the band's colour does not say whether the plan is fresh (" + kind + ")";
                var sphere = visuals.EllipsoidObject;
                if (why == null && kind == CommandKind.Safe)
                {
                    if (sphere.activeSelf) why = "the ellipsoid shows while the command is Safe";
                    else hiddenWhenSafe++;
                }
                if (why == null && kind == CommandKind.Plan && followed != null && followed.CartesianStiffness != null
                    && ReferenceEquals(visuals.Drawing.Drawn, followed))
                {
                    ellipsoidChecks++;
                    if (!sphere.activeSelf || sphere.Primitive != PrimitiveType.Sphere || sphere.transform.parent != robotBase)
                        why = "no sphere under the robot base for the plan";
                    else if (sphere.GetComponent<Collider>() != null)
                        why = "the ellipsoid has a collider";
                    else
                        why = EllipsoidError(sphere.transform.localToWorldMatrix, 0.5, robotBase, followed.CartesianStiffness, hand.position);
                }
                if (why != null)
                {
                    visualFailures++;
                    visualWhy = why;
                }
            }
            var state = session.State;
            if (!paused && state == ConnectionState.Connected && kind == CommandKind.Plan) hudConnected = GUI.LastLabel;

            if (last != state || lastCommand != kind)
            {
                changes++;
                last = state;
                lastCommand = kind;
                Emit(new Dictionary<string, object>
                {
                    { "event", "change" }, { "state", state.ToString() }, { "command", kind.ToString() },
                    { "status", paused ? null : sample.Status }, { "error", session.LastError },
                    { "answered", session.Answered }, { "connections", session.Connections },
                    { "warnings", Debug.Warnings.Count }, { "source", paused ? "session" : "sample" },
                    { "ticks_since_pause", paused ? session.Ticks - ticksAtPause : -1 },
                    { "pressure_max", Math.Round(Max(p), 3) },
                });
            }
            lock (Debug.Warnings)
            {
                for (; warningsSeen < Debug.Warnings.Count; warningsSeen++)
                    Emit(new Dictionary<string, object> { { "event", "warning" }, { "line", Debug.Warnings[warningsSeen] } });
            }
            if (frames % 25 == 0)
                Emit(new Dictionary<string, object>
                {
                    { "event", "progress" }, { "frames", frames }, { "answered", session.Answered }, { "sent", session.Sent },
                    { "plan_frames", planFrames }, { "safe_frames", safeFrames }, { "ramp_up_frames", rampUpFrames },
                    { "gizmo_checks", gizmoChecks }, { "web_requests", UnityWebRequest.Created },
                    { "attempts", attempts },
                });
            Thread.Sleep(10);  // ~ 90 frames per second with the work above
        }

        // Hold still and let the hand settle on the service's answer for the frozen angles
        // (waiting for the event, with a generous limit; nothing is judged by how long it took).
        frozen = true;
        double handError = double.NaN;
        if (sample.Planner == null)
        {
            try { Call(component, "OnDestroy"); } catch (Exception e) { exceptions++; lastException = e.ToString(); }
            Emit(new Dictionary<string, object>
            {
                { "event", "summary" }, { "frames", frames }, { "exceptions", exceptions }, { "last_exception", lastException },
                { "component", component.GetType().Name }, { "errors", Debug.Errors }, { "status", sample.Status },
                { "command", sample.Command.ToString() }, { "pressure_max", Math.Max(Max(sample.PressureA), Max(sample.PressureB)) },
                { "web_requests", UnityWebRequest.Created }, { "no_session", true },
            });
            return 0;
        }
        try
        {
            if (sample.JointAngles == null || sample.JointAngles.Length != 4) sample.JointAngles = (double[])centre0.Clone();
            Vector3 expected = ExpectedHand(url, robotBase, (double[])sample.JointAngles.Clone());
            var settle = Stopwatch.StartNew();
            do
            {
                try
                {
                    context.Pump();
                    Call(component, "Update");
                }
                catch (Exception e) { exceptions++; lastException = e.ToString(); }
                var d = expected - hand.position;
                handError = Math.Sqrt(d.x * d.x + d.y * d.y + d.z * d.z);
                Thread.Sleep(10);
            } while (!(handError < 1e-5) && settle.Elapsed.TotalSeconds < 60);
        }
        catch (Exception e) { lastException = "kinematics check: " + e.Message; }

        var drawnObjects = sample.Visuals == null ? null : new UnityEngine.Object[] { sample.Visuals.Band.gameObject, sample.Visuals.EllipsoidObject };
        try { Call(component, "OnDestroy"); } catch (Exception e) { exceptions++; lastException = e.ToString(); }
        bool visualsDestroyed = drawnObjects != null && Array.TrueForAll(drawnObjects, o => UnityEngine.Object.Destroyed.Contains(o));
        try
        {
            context.Pump();
            Call(component, "Update");
        }
        catch (Exception e) { exceptions++; lastException = "Update after OnDestroy: " + e; }
        // What was in flight ends and its UnityWebRequests are disposed (on the main thread, as
        // Unity does): pump until they all are, with a generous limit.
        var drain = Stopwatch.StartNew();
        while (UnityWebRequest.Created != UnityWebRequest.Disposed && drain.Elapsed.TotalSeconds < 60)
        {
            try { context.Pump(); } catch (Exception e) { exceptions++; lastException = e.ToString(); }
            Thread.Sleep(10);
        }
        var s2 = sample.Planner;
        Emit(new Dictionary<string, object>
        {
            { "event", "summary" }, { "frames", frames }, { "exceptions", exceptions }, { "last_exception", lastException },
            { "changes", changes }, { "plan_frames", planFrames }, { "hold_frames", holdFrames },
            { "safe_frames", safeFrames }, { "ramp_frames", rampFrames }, { "slewing_frames", slewingFrames },
            { "zero_previous", zeroPrevious }, { "stream_sends_without_t", streamSendsWithoutT },
            { "max_rate", s2.MaxRate }, { "max_rate_from_service", s2.MaxRateFromService },
            { "ramp_checks", rampChecks }, { "worst_ramp_excess_kpa", worstRampExcess },
            { "ramp_up_frames", rampUpFrames }, { "ramp_down_frames", rampDownFrames }, { "plan_mismatches", planMismatches },
            { "first_messages", firstMessages }, { "first_with_previous", firstWithPrevious },
            { "later_with_previous", laterWithPrevious }, { "sent_with_previous", sentWithPrevious }, { "sends_seen", sendsSeen },
            { "worst_previous_excess_kpa", worstPreviousExcess },
            { "longest_span_frames", longestSpan }, { "widest_attempt_gap_frames", widestGap },
            { "updates_while_paused", updatesWhilePaused }, { "faults", s2.Faults },
            { "warnings", Debug.Warnings.Count }, { "warning_lines", Debug.Warnings },
            { "log_keys", s2.Log.Keys }, { "log_suppressed", s2.Log.Suppressed }, { "run_seconds", Math.Round(Now, 3) },
            { "sent", s2.Sent }, { "answered", s2.Answered }, { "connections", s2.Connections },
            { "web_requests", UnityWebRequest.Created }, { "web_requests_disposed", UnityWebRequest.Disposed },
            { "gizmo_checks", gizmoChecks }, { "gizmo_failures", gizmoFailures }, { "gizmo_why", gizmoWhy },
            { "uses_stream", s2.UsesStream }, { "hand_error_m", handError }, { "hud", GUI.LastLabel },
            { "hud_connected", hudConnected },
            { "visual_checks", visualChecks }, { "visual_failures", visualFailures }, { "visual_why", visualWhy },
            { "ellipsoid_checks", ellipsoidChecks }, { "hidden_when_safe", hiddenWhenSafe },
            { "visuals_destroyed", visualsDestroyed },
            { "errors", Debug.Errors }, { "component", component.GetType().Name },
        });
        return 0;
    }

    static double Max(double[] a)
    {
        double m = double.NegativeInfinity;
        foreach (var x in a) m = Math.Max(m, x);
        return m;
    }
}
