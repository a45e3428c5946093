// PlanSession on a clock of its own and a transport of its own: every check is exact and
// deterministic (no network, no sleeping, no wall clock). It covers what the lifecycle run shows
// against a live service, to the kPa and the millisecond: the ramp up and down, staleness read
// from the clock, the fault, `previous`, the statuses, the backoff.
// Usage: mono session.exe. Exit code 0 only if every check passes.
using System;
using System.Collections.Generic;
using System.Linq;
using System.Threading;
using System.Threading.Tasks;
using Exoserve;
using Newtonsoft.Json;
using Newtonsoft.Json.Linq;

/// <summary>One HTTP exchange the session started: answer it when the check says so.</summary>
sealed class Exchange
{
    public string Url, Body;
    public double SentAt;
    public readonly TaskCompletionSource<HttpAnswer> Done = new TaskCompletionSource<HttpAnswer>();
    public JObject Json { get { return JObject.Parse(Body); } }
    public void Answer(string json) { Done.TrySetResult(new HttpAnswer(200, json)); }
    public void Refuse(int code, string detail)
    {
        Done.TrySetResult(new HttpAnswer(code, JsonConvert.SerializeObject(new Dictionary<string, object> { { "detail", detail } })));
    }
}

sealed class FakeTransport : IHttpTransport
{
    public readonly List<Exchange> Sent = new List<Exchange>();
    public Func<double> Clock = () => 0;
    public Exception ThrowNow;  // thrown synchronously by SendAsync, as UnityWebRequest.SendWebRequest can

    public Task<HttpAnswer> SendAsync(string method, string url, string jsonBody, IDictionary<string, string> headers,
                                      TimeSpan timeout, CancellationToken cancel)
    {
        if (ThrowNow != null) throw ThrowNow;
        var e = new Exchange { Url = url, Body = jsonBody, SentAt = Clock() };
        cancel.Register(() => e.Done.TrySetCanceled());
        Sent.Add(e);
        return e.Done.Task;
    }

    public Exchange Last { get { return Sent[Sent.Count - 1]; } }

    public void Dispose() { }
}

public static class SessionChecks
{
    static int failures, passes;

    static void Check(string name, bool ok, string why = "")
    {
        Console.WriteLine((ok ? "PASS " : "FAIL ") + name + (ok || why == "" ? "" : ": " + why));
        if (ok) passes++;
        else failures++;
    }

    static readonly double[] PA = { 300, 200, 100, 50 };
    static readonly double[] PB = { 250, 150, 120, 600 };

    static string Answer(string status, double[] a, double[] b, string message = null)
    {
        var body = new Dictionary<string, object> { { "status", status }, { "stiffness_model", "full" } };
        if (a != null) body["pressure_a"] = a;
        if (b != null) body["pressure_b"] = b;
        if (message != null) body["message"] = message;
        return JsonConvert.SerializeObject(body);
    }

    static string Show(double[] a) { return "[" + string.Join(", ", a.Select(x => x.ToString("0.######"))) + "]"; }

    static bool Same(double[] a, double[] b, double tol = 1e-9)
    {
        return a.Length == b.Length && a.Zip(b, (x, y) => Math.Abs(x - y) <= tol).All(v => v);
    }

    static double[] Add(double[] a, double d) { return a.Select(x => x + d).ToArray(); }

    static double[] Eight(double[] a, double[] b) { return a.Concat(b).ToArray(); }

    /// <summary>A session over HTTP on the fake transport and a fake clock.</summary>
    sealed class Rig
    {
        public double Now;
        public readonly FakeTransport Http = new FakeTransport();
        public readonly List<string> Lines = new List<string>();
        public readonly PlanSession Session;
        public readonly PlanRequest Request = new PlanRequest
        {
            Q = new[] { 0.7, 0.26, 0.78, 0.17 },
            Target = new BandTarget { Anchor = new[] { 0.25, -0.75, 0.35 }, Stiffness = 90 },
            Objective = Objective.Smooth,
        };
        public readonly double[] A = new double[4], B = new double[4];

        public Rig(SessionOptions options = null)
        {
            Http.Clock = () => Now;
            // The valves' rate of the packaged parameters (3000 kPa/s: 30 kPa in a 10-ms frame);
            // a rig given options with MaxRate 0 fetches it from GET /v1/model.
            // (and the gentle ramp at 300 kPa/s, half the default, which the checks' numbers use)
            options = options ?? new SessionOptions { MaxRate = 3000, SafeRampKPaPerSecond = 300 };
            options.UseStream = false;
            // (and the packaged supply, 600 kPa, with the rate: a rig with MaxRate 0 fetches both)
            if (options.MaxRate > 0 && options.PressureMax == 0) options.PressureMax = 600;
            var client = new ExoserveClient("http://fake", null, 0.5, Http);
            Session = new PlanSession(client, options, Lines.Add, () => Now);
        }

        public CommandKind Read() { return Session.ReadCommand(A, B); }

        /// <summary>Tick every 10 ms, answering each request with (a, b) as it goes out, until the
        /// command is Plan; returns the largest step of any pressure between two ticks [kPa].
        /// </summary>
        public double RunToPlan(double[] a, double[] b, string status = "ok", int limit = 1000)
        {
            double worst = 0;
            var before = new double[8];
            for (int i = 0; i < limit; i++)
            {
                Read();
                Array.Copy(A, before, 4);
                Array.Copy(B, 0, before, 4, 4);
                Session.Tick(Request);
                Http.Last.Answer(Answer(status, a, b));
                Now += 0.01;
                Session.Tick(Request);
                var kind = Read();
                for (int j = 0; j < 4; j++)
                {
                    worst = Math.Max(worst, Math.Abs(A[j] - before[j]));
                    worst = Math.Max(worst, Math.Abs(B[j] - before[4 + j]));
                }
                if (kind == CommandKind.Plan) return worst;
            }
            return double.NaN;
        }
    }

    public static int Main()
    {
        try
        {
            Enums();
            UpRampOnTheFirstAnswer();
            TheDefaultRampReachesAnyPlanWithinASecond();
            StalenessIsReadFromTheClock();
            AfterAHoldAndALateAnswer();
            AFaultMakesTheCommandSafe();
            Statuses();
            Previous();
            Backoff();
            SynchronousFailures();
            Settings();
            RenderingSessionOverHttp();
        }
        catch (Exception e)
        {
            Check("no unexpected exception", false, e.ToString());
        }
        Console.WriteLine(failures == 0 ? "ALL PASSED (" + passes + ")" : failures + " FAILED");
        return failures == 0 ? 0 : 1;
    }

    static void RenderingSessionOverHttp()
    {
        var r = new Rig(new SessionOptions { MaxRate = 3000, SafeRampKPaPerSecond = 300, RenderingSession = true });
        Check("the rendering session over HTTP is said once, plainly",
              r.Lines.Count(l => l.Contains(PlanSession.RenderingNeedsStreamNote)) == 1 && !r.Session.Rendering,
              string.Join(" | ", r.Lines.ToArray()));
        r.Session.Tick(r.Request);
        r.Session.Tick(r.Request);
        Check("over HTTP no render part goes out (the plan endpoint has none)",
              r.Http.Sent.Count >= 1 && r.Http.Last.Json["render"] == null, r.Http.Sent.Count > 0 ? r.Http.Last.Body : "nothing sent");
        Check("RenderingSession is off by default", !new SessionOptions().RenderingSession);
    }

    static void Enums()
    {
        Check("timed_out is a PlanStatus", ContractEnumConverter.Wire(PlanStatus.TimedOut) == "timed_out"
              && (PlanStatus)ContractEnumConverter.FromWire(typeof(PlanStatus), "timed_out") == PlanStatus.TimedOut);
        var t = JsonConvert.DeserializeObject<StreamAnswer>(Answer("timed_out", PA, PB, "stopped at its deadline"));
        Check("a timed_out answer reads with its pressures", t.Status == PlanStatus.TimedOut && Same(t.PressureA, PA));
        var u = JsonConvert.DeserializeObject<PlanResponse>(Answer("status_of_a_newer_service", PA, PB));
        Check("an unknown status reads Unknown, without throwing", u.Status == PlanStatus.Unknown && Same(u.PressureB, PB));
        Check("the insecure-http error says which Player setting allows it",
              TransportErrors.Explain("Insecure connection not allowed").Contains("Allow downloads over HTTP")
              && TransportErrors.Explain("Insecure connection not allowed").Contains("insecureHttpOption")
              && TransportErrors.Explain("Connection refused") == "Connection refused");
    }

    static void UpRampOnTheFirstAnswer()
    {
        var r = new Rig();
        var s = r.Session;
        Check("before the first answer: Safe at SafePressure", r.Read() == CommandKind.Safe && r.A.All(x => x == 0) && r.B.All(x => x == 0));
        s.Tick(r.Request);
        Check("the first request is sent at once", r.Http.Sent.Count == 1 && s.Sent == 1);
        r.Http.Last.Answer(Answer("ok", PA, PB));
        r.Now = 0.01;
        s.Tick(r.Request);
        var kind = r.Read();
        Check("the first answer ramps up (3 kPa in 10 ms at 300 kPa/s), it does not step",
              kind == CommandKind.Ramp && r.A.All(x => Math.Abs(x - 3) < 1e-9) && r.B.All(x => Math.Abs(x - 3) < 1e-9),
              kind + " " + Show(r.A) + " " + Show(r.B));
        // Keep answering the same plan every 10 ms: the pressures climb at the rate, each to its own
        // goal, and the command is Plan once all eight are there (600 kPa after 2 s).
        double worst = 0, planAt = double.NaN;
        var before = new double[8];
        for (int i = 0; i < 400 && double.IsNaN(planAt); i++)
        {
            Array.Copy(r.A, before, 4);
            Array.Copy(r.B, 0, before, 4, 4);
            r.Http.Last.Answer(Answer("ok", PA, PB));
            r.Now += 0.01;
            s.Tick(r.Request);
            kind = r.Read();
            for (int j = 0; j < 4; j++)
            {
                worst = Math.Max(worst, r.A[j] - before[j]);
                worst = Math.Max(worst, r.B[j] - before[4 + j]);
                if (r.A[j] < before[j] || r.B[j] < before[4 + j]) worst = double.PositiveInfinity;
            }
            if (kind == CommandKind.Plan) planAt = r.Now;
        }
        Check("the up-ramp never steps more than MaxRate x dt (the last step), never goes down", worst <= 30 + 1e-9, worst.ToString());
        Check("Plan once every pressure is within one frame of MaxRate (30 kPa) of the plan, then on it "
              + "(570 kPa at 300 kPa/s: 1.9 s)",
              Math.Abs(planAt - 1.9) < 0.011 && Same(r.A, PA, 0) && Same(r.B, PB, 0), planAt + " " + Show(r.A));
        Check("CommandPlan is the answer followed", s.CommandPlan != null && Same(s.CommandPlan.PressureA, PA));
        // Following: a new plan within MaxRate x dt is commanded as it is; one further is slewed to.
        var a1 = Add(PA, 25);
        r.Http.Last.Answer(Answer("ok", a1, PB));
        r.Now += 0.01;
        s.Tick(r.Request);
        Check("while following, a plan within MaxRate x dt (25 of 30 kPa) is commanded as it is",
              r.Read() == CommandKind.Plan && Same(r.A, a1, 0), Show(r.A));
        var a2 = Add(PA, 65);
        r.Http.Last.Answer(Answer("ok", a2, PB));
        r.Now += 0.01;
        s.Tick(r.Request);
        kind = r.Read();
        Check("a plan 40 kPa away is slewed to at MaxRate (30 kPa in 10 ms): Slewing, not Ramp",
              kind == CommandKind.Slewing && Same(r.A, Add(PA, 55)) && Same(r.B, PB, 0), kind + " " + Show(r.A));
        r.Http.Last.Answer(Answer("ok", a2, PB));
        r.Now += 0.01;
        s.Tick(r.Request);
        Check("and reached the frame after: Plan", r.Read() == CommandKind.Plan && Same(r.A, a2, 0), Show(r.A));
        // A timed-out answer at supply pressure while following: slewed to, never stepped.
        var far = new[] { 600.0, 600, 600, 600 };
        double worstSlew = 0;
        int slewing = 0;
        var prev = Eight(r.A, r.B);
        for (int i = 0; i < 100; i++)
        {
            r.Http.Last.Answer(Answer("timed_out", far, far, "stopped at its deadline"));
            r.Now += 0.01;
            s.Tick(r.Request);
            kind = r.Read();
            var now = Eight(r.A, r.B);
            for (int j = 0; j < 8; j++) worstSlew = Math.Max(worstSlew, Math.Abs(now[j] - prev[j]));
            prev = now;
            if (kind == CommandKind.Slewing) slewing++;
            else if (kind != CommandKind.Plan) slewing = -1000;
            if (kind == CommandKind.Plan) break;
        }
        Check("an answer at 600 kPa is slewed to: no bundle moves more than 30 kPa a frame, state Slewing until there",
              worstSlew <= 30 + 1e-9 && slewing > 10 && Same(r.A, far, 0), worstSlew + " " + slewing + " " + Show(r.A));
    }

    static void TheDefaultRampReachesAnyPlanWithinASecond()
    {
        // The default SafeRampKPaPerSecond: a plan at the top of the 600 kPa supply range, from
        // the safe 0 kPa, is followed (Plan) within one second of the first answer.
        Check("the default gentle ramp is 600 kPa/s", new SessionOptions().SafeRampKPaPerSecond == 600.0);
        var r = new Rig(new SessionOptions { MaxRate = 3000 });
        var top = new double[] { 600, 600, 600, 600 };
        double worst = r.RunToPlan(top, top);
        Check("from 0 kPa to a 600 kPa plan: Plan within 1 s, never more than MaxRate x dt a frame",
              r.Now <= 1.0 + 1e-9 && worst <= 30 + 1e-9 && r.A.All(x => x == 600), r.Now + " s, worst " + worst);
    }

    static void StalenessIsReadFromTheClock()
    {
        var r = new Rig();
        var s = r.Session;
        r.RunToPlan(PA, PB);
        s.Tick(r.Request);  // a request goes out and never comes back
        long ticks = s.Ticks;
        double sentAt = r.Now;
        r.Now = sentAt + 0.2;
        Check("fresh at 0.2 s", s.Command == CommandKind.Plan && s.State == ConnectionState.Connected);
        r.Now = sentAt + 0.3;
        Check("no Tick, 0.3 s later: Command reads Hold and State Stale", s.Command == CommandKind.Hold
              && s.State == ConnectionState.Stale && s.Ticks == ticks, s.Command + " " + s.State);
        var held = r.Read();
        Check("Hold keeps the plan's pressures", held == CommandKind.Hold && Same(r.A, PA, 0) && Same(r.B, PB, 0));
        r.Now = sentAt + 0.55;
        var kind = r.Read();
        // The last read was 0.25 s ago: 75 kPa of ramp since, toward 0.
        var expectA = PA.Select(x => Math.Max(0, x - 75)).ToArray();
        var expectB = PB.Select(x => Math.Max(0, x - 75)).ToArray();
        Check("no Tick, 0.55 s later: Safe, the pressures ramping down at the rate", kind == CommandKind.Safe
              && Same(r.A, expectA) && Same(r.B, expectB) && s.Ticks == ticks, kind + " " + Show(r.A) + " " + Show(r.B));
        Check("the plan's age is read from the clock, from when its request went out",
              Math.Abs(s.AnswerAge - (r.Now - (sentAt - 0.01))) < 1e-9, s.AnswerAge.ToString());
        Check("CommandPlan is null when Safe", s.CommandPlan == null);
        r.Now = sentAt + 10;
        r.Read();
        Check("the safe ramp ends at SafePressure", r.A.All(x => x == 0) && r.B.All(x => x == 0), Show(r.A));
    }

    static void AfterAHoldAndALateAnswer()
    {
        var r = new Rig();
        var s = r.Session;
        r.RunToPlan(PA, PB);
        s.Tick(r.Request);
        var late = r.Http.Last;
        r.Now += 0.3;
        s.Tick(r.Request);
        Check("Hold while the request is out", r.Read() == CommandKind.Hold);
        // An answer whose request went out 0.55 s ago is older than SafeAfterSeconds on arrival.
        r.Now += 0.25;
        late.Answer(Answer("ok", Add(PA, 100), Add(PB, -100)));
        s.Tick(r.Request);
        var kind = r.Read();
        Check("a late answer (its request 0.55 s old) is never commanded as Plan", kind == CommandKind.Safe, kind.ToString());
        Check("a new request went out", r.Http.Last != late);
        var before = (double[])r.A.Clone();
        var beforeB = (double[])r.B.Clone();
        var far = new[] { 600.0, 600, 600, 600 };
        r.Http.Last.Answer(Answer("ok", far, far));
        r.Now += 0.01;
        s.Tick(r.Request);
        kind = r.Read();
        bool ramped = true;
        for (int j = 0; j < 4; j++)
        {
            ramped &= Math.Abs(r.A[j] - (before[j] + 3)) < 1e-9 || (before[j] + 3 > 600 && r.A[j] == 600);
            ramped &= Math.Abs(r.B[j] - (beforeB[j] + 3)) < 1e-9 || (beforeB[j] + 3 > 600 && r.B[j] == 600);
        }
        Check("after the hold, the next plan is approached at the rate from where the command was",
              kind == CommandKind.Ramp && ramped, kind + " " + Show(before) + " -> " + Show(r.A));
        var worst = r.RunToPlan(far, far);
        Check("and reached without a step (at most MaxRate x dt, the last one)", worst <= 30 + 1e-9 && Same(r.A, far, 0), worst.ToString());
    }

    static void AFaultMakesTheCommandSafe()
    {
        var r = new Rig();
        var s = r.Session;
        r.RunToPlan(PA, PB);
        s.Tick(r.Request);
        var inFlight = r.Http.Last;
        s.Fault(new InvalidOperationException("jointAngles has 3 entries; it needs 4"));
        var kind = r.Read();
        Check("a fault of the frame code makes the command Safe at once", kind == CommandKind.Safe
              && s.LastError != null && s.LastError.Contains("jointAngles") && s.Faults == 1, kind + " " + s.LastError);
        Check("the fault is logged", r.Lines.Any(l => l.Contains("jointAngles")));
        Check("the pressures do not step at the fault", Same(r.A, PA, 0) && Same(r.B, PB, 0));
        // The answer to the request sent before the fault arrives: it is not commanded.
        inFlight.Answer(Answer("ok", PA, PB));
        r.Now += 0.01;
        s.Fault(new InvalidOperationException("still 3 entries"));
        kind = r.Read();
        Check("an answer to a request sent before the fault is not commanded; the command ramps down",
              kind == CommandKind.Safe && s.Answered > 0 && Same(r.A, Add(PA, -3)) && Same(r.B, Add(PB, -3)),
              kind + " " + Show(r.A));
        int sent = r.Http.Sent.Count;
        r.Now += 0.01;
        s.Tick(r.Request);  // the frame code works again
        Check("the next Tick plans again", r.Http.Sent.Count == sent + 1);
        r.Http.Last.Answer(Answer("ok", PA, PB));
        r.Now += 0.01;
        s.Tick(r.Request);
        kind = r.Read();
        Check("and is back on the plan: 6 kPa away, within one frame of MaxRate (30 kPa), the ramp leaving Safe ends",
              kind == CommandKind.Plan && Same(r.A, PA, 0), kind + " " + Show(r.A));
        r.Http.Last.Answer(Answer("ok", PA, PB));  // in flight: answered, then not commanded
        s.Fault(new InvalidOperationException("3 entries again"));
        r.Now += 0.2;  // 60 kPa down at 300 kPa/s
        s.Fault(new InvalidOperationException("3 entries again"));
        r.Now += 0.01;
        s.Tick(r.Request);
        r.Http.Last.Answer(Answer("ok", PA, PB));
        r.Now += 0.01;
        s.Tick(r.Request);
        kind = r.Read();
        Check("from further below (63 kPa), the way back up is the gentle ramp (Ramp, 3 kPa a frame)",
              kind == CommandKind.Ramp && Same(r.A, PA.Select(x => Math.Max(0, x - 63) + 3).ToArray()), kind + " " + Show(r.A));
    }

    static void Statuses()
    {
        var r = new Rig();
        var s = r.Session;
        r.RunToPlan(PA, PB);
        var a2 = Add(PA, 10);
        s.Tick(r.Request);
        r.Http.Last.Answer(Answer("timed_out", a2, PB, "planning stopped at its deadline"));
        r.Now += 0.01;
        s.Tick(r.Request);
        var kind = r.Read();
        Check("a timed_out answer's pressures are commanded like approximate or saturated ones",
              kind == CommandKind.Plan && Same(r.A, a2, 0) && s.CommandPlan.Status == PlanStatus.TimedOut, kind + " " + Show(r.A));
        Check("and it is surfaced as not ok: its status and its message are logged",
              s.LastAnswer.Status != PlanStatus.Ok && r.Lines.Any(l => l.StartsWith("exoserve: timed_out: planning stopped")),
              string.Join(" | ", r.Lines));
        var a3 = Add(PA, 20);
        r.Http.Last.Answer(Answer("status_of_a_newer_service", a3, PB));
        r.Now += 0.01;
        s.Tick(r.Request);
        kind = r.Read();
        Check("an unknown status reads Unknown and its pressures are commanded", kind == CommandKind.Plan
              && s.LastAnswer.Status == PlanStatus.Unknown && Same(r.A, a3, 0), kind + " " + Show(r.A));
        r.Http.Last.Answer(Answer("timed_out", null, null, "no plan in time"));
        r.Now += 0.01;
        s.Tick(r.Request);
        kind = r.Read();
        Check("an answer without pressures is not commanded: the plan before it stays", kind == CommandKind.Plan
              && Same(r.A, a3, 0) && s.CommandPlan.Status == PlanStatus.Unknown && s.LastAnswer.Status == PlanStatus.TimedOut,
              kind + " " + Show(r.A));
        r.Http.Last.Answer(Answer("ok", new[] { 1.0, 2, 3 }, PB));
        r.Now += 0.01;
        s.Tick(r.Request);
        kind = r.Read();
        Check("an answer with 3 pressures is not commanded and throws nothing", Same(r.A, a3, 0) && kind == CommandKind.Plan);
        r.Http.Last.Answer("{\"status\": \"ok\", \"pressure_a\": [1, 2, 3, \"NaN\"], \"pressure_b\": [1, 2, 3, 4]}");
        r.Now += 0.01;
        s.Tick(r.Request);
        kind = r.Read();
        Check("an answer with a NaN pressure is not commanded", Same(r.A, a3, 0), Show(r.A));
        Check("the plans it does not command are logged", r.Lines.Any(l => l.Contains("not commanded")));
        r.Now += 0.3;
        Check("the plan kept ages as usual", s.Command == CommandKind.Hold);
    }

    static void Previous()
    {
        var r = new Rig();
        var s = r.Session;
        s.Tick(r.Request);
        var first = r.Http.Last.Json["previous"];
        Check("smooth: the first request, the command Safe at 0 kPa, sends no previous (never a 0-kPa one)",
              first == null && r.Http.Last.Json["t"] == null, r.Http.Last.Body);
        r.Http.Last.Answer(Answer("ok", PA, PB));
        r.Now += 0.01;
        s.Tick(r.Request);
        Check("nor while the command ramps up from Safe", r.Read() == CommandKind.Ramp && r.Http.Last.Json["previous"] == null, r.Http.Last.Body);
        r.Http.Last.Answer(Answer("ok", PA, PB));
        r.RunToPlan(PA, PB);
        var moving = PA;
        for (int i = 0; i < 20; i++)
        {
            r.Now += 0.01;
            s.Tick(r.Request);
            var kind = r.Read();
            var sent = r.Http.Last.Json["previous"];
            if (sent == null || !Same(sent["pressure_a"].ToObject<double[]>(), r.A, 0) || !Same(sent["pressure_b"].ToObject<double[]>(), r.B, 0))
            {
                Check("each smooth request carries the command at the time it went out", false, kind + " " + r.Http.Last.Body + " vs " + Show(r.A));
                return;
            }
            moving = Add(moving, 50);  // faster than the valves: the command slews behind it
            r.Http.Last.Answer(Answer("ok", moving, PB));
        }
        Check("each smooth request carries the command at the time it went out (20 slewing frames)", true);
        Check("the caller's request is left without previous", r.Request.Previous == null);
        Check("LastSentJson is what went out", s.LastSentJson == r.Http.Last.Body);
        r.Request.Objective = Objective.MinPressure;
        r.Now += 0.01;
        s.Tick(r.Request);
        Check("min_pressure sends no previous", r.Http.Last.Json["previous"] == null, r.Http.Last.Body);
        r.Http.Last.Answer(Answer("ok", PA, PB));
        var own = new Previous { PressureA = new[] { 1.0, 2, 3, 4 } };
        r.Request.Objective = Objective.Smooth;
        r.Request.Previous = own;
        r.Now += 0.01;
        s.Tick(r.Request);
        var sentOwn = r.Http.Last.Json["previous"];
        Check("a caller's own previous is sent as given and left in place", sentOwn != null
              && Same(sentOwn["pressure_a"].ToObject<double[]>(), own.PressureA, 0) && sentOwn["pressure_b"] == null
              && ReferenceEquals(r.Request.Previous, own), r.Http.Last.Body);
    }

    static void Backoff()
    {
        var r = new Rig();
        var s = r.Session;
        var attempts = new List<double>();
        int seen = 0;
        for (int i = 0; i < 30000; i++)  // 30 s of 1 ms frames
        {
            s.Tick(r.Request);
            while (seen < r.Http.Sent.Count)
            {
                attempts.Add(r.Now);
                r.Http.Sent[seen++].Refuse(401, "invalid or missing API key");
            }
            r.Now += 0.001;
        }
        Check("a refused key: every attempt refused, the command Safe", s.Answered == 0 && r.Read() == CommandKind.Safe
              && s.LastError != null && s.LastError.Contains("401"), s.LastError);
        bool ok = attempts.Count >= 5;
        var why = new List<string>();
        for (int k = 1; k < attempts.Count; k++)
        {
            double d = Math.Min(5.0, 0.25 * Math.Pow(2, k - 1));
            double gap = attempts[k] - attempts[k - 1] - 0.001;  // less the frame that collects the refusal
            bool inRange = gap >= d / 2 - 0.0015 && gap <= d + 0.0015;
            ok &= inRange;
            why.Add(gap.ToString("0.000") + (inRange ? "" : "!") + " in [" + (d / 2) + ", " + d + "]");
        }
        Check("a refused key backs off: each delay in [d/2, d], d doubling from 0.25 s to 5 s", ok, string.Join("; ", why));
        Check("30 s of frames, a handful of attempts", attempts.Count <= 20, attempts.Count.ToString());
        Check("and a handful of log lines", r.Lines.Count <= 8 && s.Log.Suppressed > 0, r.Lines.Count + " lines");
    }

    static void SynchronousFailures()
    {
        var r = new Rig();
        var s = r.Session;
        r.Http.ThrowNow = new ExoserveException(0, "POST http://fake/v1/plan: Insecure connection not allowed");
        s.Tick(r.Request);
        r.Now += 0.001;
        s.Tick(r.Request);
        Check("a request that fails synchronously is a failure: LastError, Disconnected",
              s.LastError != null && s.LastError.Contains("Insecure connection") && s.State == ConnectionState.Disconnected,
              s.LastError + " " + s.State);
        int sent = s.Sent;
        r.Now += 0.001;
        s.Tick(r.Request);
        Check("and it backs off instead of retrying every frame", s.Sent == sent, s.Sent + " vs " + sent);
        Check("it is logged", r.Lines.Any(l => l.Contains("Insecure connection")));
        var bad = new Rig();
        bad.Request.Arm = Arm.Unknown;  // cannot be sent
        bad.Session.Tick(bad.Request);
        Check("a request that cannot be serialised: Tick does not throw, the error says why",
              bad.Session.LastError != null && bad.Session.LastError.Contains("Unknown"), bad.Session.LastError);
    }

    static void Settings()
    {
        var r = new Rig(new SessionOptions { SafePressure = 50 });
        r.Read();
        Check("the command starts at SafePressure", r.A.All(x => x == 50) && r.B.All(x => x == 50));
        bool nanRamp = false;
        try { new Rig(new SessionOptions { SafeRampKPaPerSecond = double.NaN }); }
        catch (ArgumentOutOfRangeException e) { nanRamp = e.Message.Contains("SafeRampKPaPerSecond"); }
        Check("a NaN ramp rate is refused (it could never reach the safe pressure)", nanRamp);
        bool threw = false;
        try { new Rig(new SessionOptions { SafePressure = double.NaN }); }
        catch (ArgumentOutOfRangeException) { threw = true; }
        Check("a NaN SafePressure is refused", threw);
        var m = new Rig(new SessionOptions());
        m.Session.Tick(m.Request);
        Check("MaxRate 0: GET /v1/model goes first, no plan before the valves' rate is known",
              m.Http.Sent.Count == 1 && m.Http.Last.Url.EndsWith("/v1/model") && double.IsNaN(m.Session.MaxRate)
              && m.Session.State == ConnectionState.Connecting, m.Http.Last.Url + " " + m.Session.State);
        m.Http.Last.Answer("{\"actuator\": {\"valve_max_rate\": 1000.0, \"pressure_min\": 0.0, \"pressure_max\": 600.0}}");
        m.Now += 0.01;
        m.Session.Tick(m.Request);
        Check("its actuator.valve_max_rate is MaxRate, and the plan goes out",
              m.Session.MaxRate == 1000 && m.Session.MaxRateFromService && m.Http.Last.Url.EndsWith("/v1/plan"), m.Session.MaxRate.ToString());
        var worstM = m.RunToPlan(PA, PB);
        Check("and bounds the last step (1000 kPa/s x 10 ms)", worstM <= 10 + 1e-9 && worstM > 3, worstM.ToString());
        var none = new Rig(new SessionOptions());
        none.Session.Tick(none.Request);
        none.Http.Last.Answer("{\"actuator\": {}}");
        none.Now += 0.01;
        none.Session.Tick(none.Request);
        Check("a model without a valve rate nor a supply: no plan, the error says to set MaxRate and PressureMax, and it backs off",
              none.Http.Sent.Count == 1 && none.Session.LastError != null && none.Session.LastError.Contains("MaxRate")
              && none.Session.LastError.Contains("PressureMax")
              && none.Session.State == ConnectionState.Disconnected, none.Session.LastError);
        bool refused = false;
        try { new Rig(new SessionOptions { MaxRate = double.NaN }); }
        catch (ArgumentOutOfRangeException) { refused = true; }
        Check("a NaN MaxRate is refused", refused && SettingsCheck.Problems("http://h:1", 0.5, 0, new SessionOptions { MaxRate = -1 })
              .Any(x => x.Contains("MaxRate")));
        var d = new Rig();
        d.RunToPlan(PA, PB);
        d.Session.Dispose();
        int sent = d.Http.Sent.Count;
        d.Now += 0.01;
        d.Session.Tick(d.Request);
        Check("after Dispose, Tick sends nothing", d.Http.Sent.Count == sent);
        d.Now += 1.0;
        Check("and the command ages to Safe", d.Session.Command == CommandKind.Safe);
    }
}
