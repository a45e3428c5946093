// PlanSession over the stream against a live service, the hand moving (J1 +-0.3 rad at 0.5 Hz
// around a band pose), with the Unity package's defaults (objective smooth, SafePressure 0 kPa,
// MaxRate from /v1/model). Every frame it reads the command and checks the slew: between two
// reads no bundle moved more than MaxRate x the time between them (the session and this program
// share one clock; the bound uses the outer times of the two reads), and in Safe and Ramp no more
// than the gentle SafeRampKPaPerSecond. It checks what went out too: `t` on every message,
// increasing; never a `previous` at 0 kPa; on the first message of each stream, `previous` (the
// command) exactly when the command was a plan's. tests/test_unity_sample.py and
// bench/bench_unity_slew.py run it while they kill, stop and restart the service.
//
// Usage: mono slew.exe http://127.0.0.1:PORT [safe-after SECONDS] [rendering [no-lead]]
// "rendering": the service's rendering session (SessionOptions.RenderingSession); its answers are
// valve leads, and with the package's RenderingLead the bound checked is on the valves' pressure
// by the session's model (ReadValveModel), the command within MaxRate x tau_v of it; "no-lead":
// RenderingLead false, the command itself bounded as outside a rendering session.
// Commands on stdin, one a line: "phase NAME" (the figures from here on count in a phase of that
// name; the first is "start"), "quit". Output: one JSON object per line: {"event": "change"}
// when the link state or the command kind changes, {"event": "progress"} every 50 frames,
// {"event": "summary", "phases": {...}} at the end. Nothing here judges a duration: the figures
// are counts of frames and pressures against the clock the run had.
using System;
using System.Collections.Concurrent;
using System.Collections.Generic;
using System.Diagnostics;
using System.Globalization;
using System.Threading;
using Exoserve;
using Newtonsoft.Json;
using Newtonsoft.Json.Linq;

sealed class Phase
{
    public string Name;
    public double StartedAt;
    public int Frames, FramesAfterFirstSecond, FollowingAfterFirstSecond;
    public int Plan, Slewing, Ramp, Hold, Safe;
    public double WorstExcessKPa = double.NegativeInfinity;   // the command's step - its bound, worst frame
    public double WorstGentleExcessKPa = double.NegativeInfinity;  // Safe and Ramp: step - SafeRamp x dt
    public double WorstStepKPa, WorstStepBoundKPa;            // the largest step and its bound then
    public int Sent, Answered, TimedOut, RateLimited, OtherStatus, FramesWithARefusal;
    public int FirstMessages, FirstWithPrevious, FirstWithoutPreviousWhilePlan, FirstWithPreviousWhileNotPlan;
    public int ZeroPrevious, WithoutT, TNotIncreasing;
    public double WorstPreviousOffKPa = double.NegativeInfinity;  // previous sent vs the command read then, less the slew
    // A rendering session with the lead bounded by the valves' model (LeadBounded): the bound
    // above is MaxRate x (dt + 2 tau) while the command follows a plan; these say more.
    public int StepsBeyondMaxRate;                              // frames whose command stepped > MaxRate x dt
    public double WorstLeadExcessKPa = double.NegativeInfinity; // |command - model| - MaxRate x tau_v
    public int AsAnswered;                                      // frames commanding the latest answer as it came

    public Dictionary<string, object> Figures()
    {
        return new Dictionary<string, object>
        {
            { "frames", Frames }, { "frames_after_first_second", FramesAfterFirstSecond },
            { "following_after_first_second", FollowingAfterFirstSecond },
            { "following_fraction", FramesAfterFirstSecond == 0 ? double.NaN : (double)FollowingAfterFirstSecond / FramesAfterFirstSecond },
            { "plan", Plan }, { "slewing", Slewing }, { "ramp", Ramp }, { "hold", Hold }, { "safe", Safe },
            { "worst_excess_kpa", WorstExcessKPa }, { "worst_gentle_excess_kpa", WorstGentleExcessKPa },
            { "worst_step_kpa", WorstStepKPa }, { "worst_step_bound_kpa", WorstStepBoundKPa },
            { "sent", Sent }, { "answered", Answered }, { "timed_out", TimedOut }, { "rate_limited", RateLimited },
            { "other_status", OtherStatus }, { "frames_with_a_refusal", FramesWithARefusal },
            { "first_messages", FirstMessages }, { "first_with_previous", FirstWithPrevious },
            { "first_without_previous_while_plan", FirstWithoutPreviousWhilePlan },
            { "first_with_previous_while_not_plan", FirstWithPreviousWhileNotPlan },
            { "zero_previous", ZeroPrevious }, { "without_t", WithoutT }, { "t_not_increasing", TNotIncreasing },
            { "worst_previous_off_kpa", WorstPreviousOffKPa },
            { "steps_beyond_max_rate", StepsBeyondMaxRate }, { "worst_lead_excess_kpa", WorstLeadExcessKPa },
            { "as_answered", AsAnswered },
        };
    }
}

public static class SlewRun
{
    static readonly Stopwatch Watch = Stopwatch.StartNew();
    static double Now() { return Watch.Elapsed.TotalSeconds; }

    static void Emit(Dictionary<string, object> line)
    {
        line["clock"] = Math.Round(Now(), 3);  // for a reader of the log; no check uses it
        Console.WriteLine(JsonConvert.SerializeObject(line));
        Console.Out.Flush();
    }

    static bool IsPlanKind(CommandKind k)
    {
        return k == CommandKind.Plan || k == CommandKind.Slewing || k == CommandKind.Hold;
    }

    public static int Main(string[] args)
    {
        string url = args.Length > 0 ? args[0] : "http://127.0.0.1:8000";
        var options = new SessionOptions();  // the package's defaults (SafePressure 0, MaxRate 0: the service's)
        int at = Array.IndexOf(args, "safe-after");
        if (at > 0 && at + 1 < args.Length)
            options.SafeAfterSeconds = double.Parse(args[at + 1], CultureInfo.InvariantCulture);
        options.RenderingSession = Array.IndexOf(args, "rendering") > 0;
        options.RenderingLead = Array.IndexOf(args, "no-lead") < 0;
        var commands = new ConcurrentQueue<string>();
        var reader = new Thread(() =>
        {
            string line;
            while ((line = Console.In.ReadLine()) != null) commands.Enqueue(line.Trim());
            commands.Enqueue("quit");
        }) { IsBackground = true };
        reader.Start();

        var client = new ExoserveClient(url, null, 0.5);
        var session = new PlanSession(client, options, null, Now);
        var centre = new[] { 0.7, 0.26, 0.78, 0.17 };
        var request = new PlanRequest
        {
            Frame = Frame.Unity,
            Q = (double[])centre.Clone(),
            Target = new BandTarget { Anchor = new[] { 0.25, -0.75, 0.35 }, Stiffness = 90 },
            Objective = Objective.Smooth,  // the Unity package's default (ExoserveSettings, the sample)
        };
        var phases = new List<Phase>();
        var phase = new Phase { Name = "start", StartedAt = Now() };
        phases.Add(phase);
        var a = new double[4];
        var b = new double[4];
        var prev = new double[8];
        var p = new double[8];
        var ma = new double[4];
        var mb = new double[4];
        var model = new double[8];
        bool havePrev = false;
        double prevT0 = 0;
        CommandKind prevKind = CommandKind.Safe;
        int lastSent = 0, lastAnswered = 0, lastConnections = 0;
        double lastT = double.NegativeInfinity;
        var lastChange = "";
        PlanResponse lastAnswer = null;
        bool quit = false;
        while (!quit)
        {
            string command;
            while (commands.TryDequeue(out command))
            {
                if (command == "quit") quit = true;
                else if (command.StartsWith("phase "))
                {
                    phase = new Phase { Name = command.Substring(6), StartedAt = Now() };
                    phases.Add(phase);
                    havePrev = false;  // a phase's figures start at its first frame
                }
            }
            if (quit) break;
            double t = Now();
            request.Q[0] = centre[0] + 0.3 * Math.Sin(2 * Math.PI * 0.5 * t);  // J1 +-0.3 rad at 0.5 Hz
            double t0 = Now();
            session.Tick(request);
            var kind = session.ReadCommand(a, b);
            session.ReadValveModel(ma, mb);
            double t1 = Now();
            Array.Copy(a, p, 4);
            Array.Copy(b, 0, p, 4, 4);
            Array.Copy(ma, model, 4);
            Array.Copy(mb, 0, model, 4, 4);
            double rate = session.MaxRate;
            bool leadBounded = session.LeadBounded && session.ValveTimeConstant > 0;
            phase.Frames++;
            var followed = session.CommandPlan;
            if (kind == CommandKind.Plan && followed != null && followed.PressureA != null)
            {
                bool same = true;
                for (int i = 0; i < 4; i++) same &= a[i] == followed.PressureA[i] && b[i] == followed.PressureB[i];
                if (same) phase.AsAnswered++;
            }
            if (leadBounded && rate > 0)
            {
                double lead = 0;
                for (int i = 0; i < 8; i++) lead = Math.Max(lead, Math.Abs(p[i] - model[i]));
                phase.WorstLeadExcessKPa = Math.Max(phase.WorstLeadExcessKPa, lead - (rate * session.ValveTimeConstant + 1e-6));
            }
            if (havePrev)
            {
                // Every check is of the command's step: at most MaxRate x dt, or in a lead-bound
                // session while it follows a plan (Plan, Slewing, Hold, in both frames) MaxRate x
                // (dt + 2 tau), each command within MaxRate x tau of the modelled valves (above)
                double step = 0;
                for (int i = 0; i < 8; i++) step = Math.Max(step, Math.Abs(p[i] - prev[i]));
                double dt = t1 - prevT0;
                if (rate > 0 && step > rate * dt + 1e-6) phase.StepsBeyondMaxRate++;
                bool follows = IsPlanKind(kind) && IsPlanKind(prevKind);
                double allowed = leadBounded && follows ? dt + 2 * session.ValveTimeConstant : dt;
                if (rate > 0)
                {
                    double bound = rate * allowed + 1e-6;
                    if (step - bound > phase.WorstExcessKPa) phase.WorstExcessKPa = step - bound;
                    if (step > phase.WorstStepKPa)
                    {
                        phase.WorstStepKPa = step;
                        phase.WorstStepBoundKPa = bound;
                    }
                }
                else if (step > 0) phase.WorstExcessKPa = Math.Max(phase.WorstExcessKPa, step);  // moved without a rate
                bool gentleOnly = (kind == CommandKind.Safe || kind == CommandKind.Ramp)
                                  && (prevKind == CommandKind.Safe || prevKind == CommandKind.Ramp);
                if (gentleOnly && kind == CommandKind.Safe)
                {
                    double g = Math.Min(options.SafeRampKPaPerSecond, rate > 0 ? rate : double.PositiveInfinity);
                    phase.WorstGentleExcessKPa = Math.Max(phase.WorstGentleExcessKPa, step - (g * dt + 1e-6));
                }
            }
            switch (kind)
            {
                case CommandKind.Plan: phase.Plan++; break;
                case CommandKind.Slewing: phase.Slewing++; break;
                case CommandKind.Ramp: phase.Ramp++; break;
                case CommandKind.Hold: phase.Hold++; break;
                default: phase.Safe++; break;
            }
            if (t1 - phase.StartedAt > 1.0)
            {
                phase.FramesAfterFirstSecond++;
                if (kind == CommandKind.Plan || kind == CommandKind.Slewing) phase.FollowingAfterFirstSecond++;
            }

            // What went out this frame.
            if (session.Sent != lastSent && session.LastSentJson != null)
            {
                phase.Sent += session.Sent - lastSent;
                lastSent = session.Sent;
                var sent = JObject.Parse(session.LastSentJson);
                var tt = sent["t"];
                if (tt == null) phase.WithoutT++;
                else
                {
                    double tv = tt.Value<double>();
                    if (!(tv > lastT)) phase.TNotIncreasing++;
                    lastT = tv;
                }
                var previous = sent["previous"] as JObject;
                bool first = session.Connections != lastConnections;
                if (previous != null)
                {
                    var pa = previous["pressure_a"].ToObject<double[]>();
                    var pb = previous["pressure_b"].ToObject<double[]>();
                    bool zero = true;
                    double off = 0;
                    for (int i = 0; i < 4; i++)
                    {
                        zero &= pa[i] == 0 && pb[i] == 0;
                        off = Math.Max(off, Math.Max(Math.Abs(pa[i] - a[i]), Math.Abs(pb[i] - b[i])));
                    }
                    if (zero) phase.ZeroPrevious++;
                    // The command when it went out (inside this Tick) vs the command read after it.
                    phase.WorstPreviousOffKPa = Math.Max(phase.WorstPreviousOffKPa, off - ((rate > 0 ? rate : 0) * (t1 - t0) + 1e-6));
                }
                if (first)
                {
                    lastConnections = session.Connections;
                    phase.FirstMessages++;
                    if (previous != null) phase.FirstWithPrevious++;
                    // The kind when the message went out is the one before this frame's read.
                    if (previous == null && IsPlanKind(prevKind) && havePrev) phase.FirstWithoutPreviousWhilePlan++;
                    if (previous != null && !IsPlanKind(prevKind)) phase.FirstWithPreviousWhileNotPlan++;
                }
            }
            if (session.Answered != lastAnswered)
            {
                phase.Answered += session.Answered - lastAnswered;
                lastAnswered = session.Answered;
                var answer = session.LastAnswer;
                if (answer != null && !ReferenceEquals(answer, lastAnswer))
                {
                    if (answer.Status == PlanStatus.TimedOut) phase.TimedOut++;
                    else if (answer.Status == PlanStatus.RateLimited) phase.RateLimited++;
                    else if (answer.Status != PlanStatus.Ok) phase.OtherStatus++;
                }
                lastAnswer = answer;
            }
            if (session.LastError != null && session.LastError.Contains("refused")) phase.FramesWithARefusal++;

            var state = session.State;
            var change = state + "/" + kind;
            if (change != lastChange)
            {
                lastChange = change;
                Emit(new Dictionary<string, object>
                {
                    { "event", "change" }, { "state", state.ToString() }, { "command", kind.ToString() },
                    { "connections", session.Connections }, { "answered", session.Answered }, { "error", session.LastError },
                    { "phase", phase.Name },
                });
            }
            if (phase.Frames % 50 == 0)
                Emit(new Dictionary<string, object>
                {
                    { "event", "progress" }, { "phase", phase.Name }, { "frames", phase.Frames },
                    { "answered", session.Answered }, { "connections", session.Connections },
                    { "max_rate", rate },
                });
            Array.Copy(p, prev, 8);
            prevT0 = t0;
            prevKind = kind;
            havePrev = true;
            Thread.Sleep(10);  // ~ 90 frames a second
        }
        var figures = new Dictionary<string, object>();
        foreach (var ph in phases) figures[ph.Name] = ph.Figures();
        Emit(new Dictionary<string, object>
        {
            { "event", "summary" }, { "phases", figures }, { "max_rate", session.MaxRate },
            { "max_rate_from_service", session.MaxRateFromService }, { "safe_ramp", options.SafeRampKPaPerSecond },
            { "connections", session.Connections }, { "sent", session.Sent }, { "answered", session.Answered },
        });
        session.Dispose();
        client.Dispose();
        return 0;
    }
}
