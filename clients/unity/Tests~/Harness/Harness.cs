// Console harness: drives ExoserveClient against a running service and checks real results.
// Usage: mono harness.exe http://127.0.0.1:8000 [api-key]. Exit code 0 only if every check passes.
// (mcs rejects `async Task Main`, so Main blocks on each task.)
using System;
using System.Collections.Generic;
using System.Linq;
using Exoserve;
using Newtonsoft.Json;

public static class Harness
{
    static int failures;
    static readonly double[] Q = { 0.7, 0.26, 0.78, 0.17 };
    static readonly double[] AnchorRobot = { 0.35, -0.25, -0.75 };

    static void Check(string name, bool ok, string why = "")
    {
        Console.WriteLine((ok ? "PASS " : "FAIL ") + name + (ok || why == "" ? "" : ": " + why));
        if (!ok) failures++;
    }

    static bool Close(double a, double b, double rel = 1e-6, double abs = 1e-9)
    {
        return Math.Abs(a - b) <= abs + rel * Math.Max(Math.Abs(a), Math.Abs(b));
    }

    static bool Close(double[] a, double[] b, double rel = 1e-6, double abs = 1e-9)
    {
        return a.Length == b.Length && a.Zip(b, (x, y) => Close(x, y, rel, abs)).All(v => v);
    }

    // Robot (x, y, z) -> Unity (-y, z, x).
    static double[] ToUnity(double[] v) { return new[] { -v[1], v[2], v[0] }; }

    static double Along(double[][] compliance, double[] c)
    {
        double n = Math.Sqrt(c.Sum(x => x * x));
        var u = c.Select(x => x / n).ToArray();
        double s = 0;
        for (int i = 0; i < 3; i++)
            for (int j = 0; j < 3; j++)
                s += u[i] * compliance[i][j] * u[j];
        return 1.0 / s;
    }

    public static int Main(string[] args)
    {
        string url = args.Length > 0 ? args[0] : "http://127.0.0.1:8000";
        string key = args.Length > 1 ? args[1] : null;
        try { Run(url, key); }
        catch (Exception e)
        {
            Console.WriteLine("FAIL unexpected exception: " + e);
            failures++;
        }
        Console.WriteLine(failures == 0 ? "ALL PASSED" : failures + " FAILED");
        return failures == 0 ? 0 : 1;
    }

    static void Run(string url, string key)
    {
        using (var client = new ExoserveClient(url, key, 10.0))
        {
            Check("health", client.HealthAsync().Result.Status == "ok");

            var model = client.ModelAsync().Result;
            Check("model arms", model.Arms.Count == 2 && model.Arms[0].Joints.Count == 4,
                  model.Arms.Count + " arms");
            Check("model limits carry the plan deadline", model.Limits.PlanDeadlineMs > 0, model.Limits.PlanDeadlineMs + " ms");
            Check("model actuation range", model.Arms[0].Joints[2].ActuationRange.Length == 2 &&
                  model.Actuator.PressureMax == 600.0);

            var kr = client.KinematicsAsync(new KinematicsRequest { Frame = Frame.Robot, Q = Q }).Result;
            var ku = client.KinematicsAsync(new KinematicsRequest { Q = Q }).Result;  // unity is the default
            Check("kinematics unity position = P robot", Close(ku.Position, ToUnity(kr.Position), 1e-12, 1e-12));
            bool rows = true;
            for (int j = 0; j < 4; j++)
            {
                var col = new[] { kr.Jacobian[0][j], kr.Jacobian[1][j], kr.Jacobian[2][j] };
                var cu = ToUnity(col);
                for (int i = 0; i < 3; i++) rows &= Close(ku.Jacobian[i][j], cu[i], 1e-12, 1e-12);
            }
            Check("kinematics unity Jacobian rows = P J", rows);

            // Plan a band target in Unity coordinates, then check it with /v1/stiffness.
            var anchorU = ToUnity(AnchorRobot);
            var plan = client.PlanAsync(new PlanRequest
            {
                Q = Q, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 },
            }).Result;
            Check("plan status ok", plan.Status == PlanStatus.Ok, plan.Status + " " + plan.Message);
            Check("plan achieved = target", plan.AchievedStiffness.HasValue && Close(plan.AchievedStiffness.Value, 90.0));
            var st = client.StiffnessAsync(new StiffnessRequest { Q = Q, PressureA = plan.PressureA, PressureB = plan.PressureB }).Result;
            Check("stiffness torque = torque command", Close(st.JointTorque, plan.TorqueCommand, 1e-6, 1e-8));
            Check("stiffness torque = gravity", Close(st.JointTorque, kr.GravityTorque, 1e-6, 1e-8));
            var band = plan.Position.Zip(anchorU, (x, a) => a - x).ToArray();
            Check("stiffness along the band = achieved", Close(Along(st.CartesianCompliance, band), 90.0, 1e-6));

            // The same request already serialised (what PlanSession sends): the same plan.
            var planJson = client.PlanJsonAsync(ExoserveClient.Serialize(new PlanRequest
            {
                Q = Q, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 },
            })).Result;
            Check("PlanJsonAsync = PlanAsync", planJson.Status == plan.Status && Close(planJson.PressureA, plan.PressureA, 1e-9, 1e-9));

            // The same plan asked in the robot frame: same pressures, conjugated matrices.
            var planR = client.PlanAsync(new PlanRequest
            {
                Frame = Frame.Robot, Q = Q, Target = new BandTarget { Anchor = AnchorRobot, Stiffness = 90.0 },
            }).Result;
            Check("robot and unity plans agree", Close(planR.PressureA, plan.PressureA, 1e-9, 1e-9));
            // K_unity = P K_robot P^T, i.e. K_u[i][j] = K_r[p(i)][p(j)] with signs.
            int[] perm = { 1, 2, 0 };
            double[] sign = { -1, 1, 1 };
            bool conj = true;
            for (int i = 0; i < 3; i++)
                for (int j = 0; j < 3; j++)
                    conj &= Close(plan.CartesianStiffness[i][j],
                                  sign[i] * sign[j] * planR.CartesianStiffness[perm[i]][perm[j]], 1e-9, 1e-7);
            Check("unity stiffness = P K P^T", conj);

            // Other target kinds.
            var m = client.PlanAsync(new PlanRequest
            {
                Q = Q,
                Target = new MatrixTarget { Stiffness = new[] { new[] { 80.0, 0, 0 }, new[] { 0, 90.0, 0 }, new[] { 0, 0, 100.0 } } },
            }).Result;
            Check("matrix target answered", m.Residual.HasValue && m.PressureA.Length == 4);
            var d = client.PlanAsync(new PlanRequest
            {
                Q = Q, Target = new DirectionTarget { Direction = new[] { 0.0, 1.0, 0.0 }, Stiffness = 50.0 },
            }).Result;
            Check("direction target", d.Status == PlanStatus.Ok || d.Status == PlanStatus.SaturatedLow || d.Status == PlanStatus.SaturatedHigh);
            var lb = client.PlanAsync(new PlanRequest
            {
                Q = Q,
                Target = new MinStiffnessTarget { Directions = new[] { new[] { 1.0, 0, 0 }, new[] { 0, 0, 1.0 } }, Stiffness = new[] { 30.0, 30.0 } },
            }).Result;
            Check("min_stiffness target", lb.PressureB.Length == 4);

            // A trajectory, smooth.
            var points = new List<TrajectoryPoint>();
            for (int i = 0; i < 10; i++)
                points.Add(new TrajectoryPoint
                {
                    Q = new[] { 0.5 + 0.02 * i, 0.2, 0.6 + 0.02 * i, 0.1 },
                    Target = new BandTarget { Anchor = anchorU, Stiffness = 60.0 },
                });
            var traj = client.PlanTrajectoryAsync(new TrajectoryRequest { Objective = Objective.Smooth, Points = points }).Result;
            Check("trajectory length", traj.Points.Count == 10);
            Check("trajectory meets the band", traj.Points.All(p => p.Status != PlanStatus.Ok || Close(p.AchievedStiffness.Value, 60.0)));
            var compact = client.PlanTrajectoryAsync(new TrajectoryRequest
            {
                Objective = Objective.Smooth, Points = points, Fields = new List<string> { "status", "pressure_a", "pressure_b" },
            }).Result;
            Check("compact trajectory: the fields asked, the same pressures", compact.Points.Count == 10
                  && compact.Points.Zip(traj.Points, (c, f) => c.Status == f.Status && Close(c.PressureA, f.PressureA, 1e-12, 1e-12)
                                                              && c.CartesianStiffness == null && c.Position == null).All(v => v));

            // A bad request surfaces the service's detail.
            try
            {
                client.PlanAsync(new PlanRequest { Q = new[] { 0.7, 0.26, 1.7, 0.17 }, Target = new BandTarget { Anchor = anchorU, Stiffness = 60 } }).Wait();
                Check("bad request raises", false, "no exception");
            }
            catch (AggregateException e)
            {
                var ex = e.InnerException as ExoserveException;
                Check("bad request raises ExoserveException with detail",
                      ex != null && ex.StatusCode == 422 && ex.Detail.Contains("actuation range"),
                      e.InnerException.Message);
            }
            try
            {
                client.PlanAsync(new PlanRequest { Q = new[] { double.NaN, 0, 0, 0 }, Target = new BandTarget { Anchor = anchorU, Stiffness = 60 } }).Wait();
                Check("NaN raises", false, "no exception");
            }
            catch (AggregateException e)
            {
                var ex = e.InnerException as ExoserveException;
                Check("NaN gets a 422", ex != null && ex.StatusCode == 422, e.InnerException.Message);
            }

            // The WebSocket stream: answers, an error that keeps the connection, answers again.
            using (var stream = client.OpenStreamAsync().Result)
            {
                var a1 = stream.PlanAsync(new StreamRequest { Q = Q, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 } }).Result;
                Check("stream answer", a1.Status == PlanStatus.Ok && a1.Id == 1 && Close(a1.PressureA, plan.PressureA, 1e-9, 1e-9));
                try
                {
                    stream.PlanAsync(new StreamRequest { Q = new[] { 0.7, 0.26, 1.7, 0.17 }, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 } }).Wait();
                    Check("stream error raises", false, "no exception");
                }
                catch (AggregateException e)
                {
                    var ex = e.InnerException as ExoserveException;
                    Check("stream error carries the detail", ex != null && ex.Detail.Contains("actuation range"), e.InnerException.Message);
                }
                var a3 = stream.PlanAsync(new StreamRequest { Q = Q, Target = new BandTarget { Anchor = anchorU, Stiffness = 70.0 } }).Result;
                Check("stream open after an error", a3.Status == PlanStatus.Ok && Close(a3.AchievedStiffness.Value, 70.0));
            }

            // The rendering session: t, qd, the intended hand motion and the energy go out; the
            // answer's pressures are the valves' command, Render the plan it leads to.
            using (var stream = client.OpenStreamAsync().Result)
            {
                var frame = new RenderFrame
                {
                    Qd = new[] { 0.1, 0.0, 0.0, 0.0 },
                    HandVelocity = new[] { 0.0, 0.0, 0.2 },
                    HandAcceleration = new[] { 0.0, 0.0, 1.5 },
                    IntentT = 10.005,
                    InjectedEnergy = -0.01,
                    Posture = Q,
                };
                var r1 = stream.PlanAsync(new StreamRequest { Q = Q, T = 10.0, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 }, Render = frame }).Result;
                Check("render opens the session", r1.Render != null && r1.Render.Opened && r1.Render.QRef.Length == 4
                      && r1.Render.PlanPressureA.Length == 4 && r1.Render.Alpha == 1.0, r1.Render == null ? "no render" : "");
                Check("render feeds the intended motion forward", r1.Render != null
                      && r1.Render.FeedforwardTorque.Any(x => Math.Abs(x) > 1e-3));
                var r2 = stream.PlanAsync(new StreamRequest { Q = Q, T = 10.0 + 1.0 / 90, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 }, Render = new RenderFrame() }).Result;
                Check("render goes on in the session", r2.Render != null && !r2.Render.Opened && r2.PressureA.Length == 4);
                try
                {
                    stream.PlanAsync(new StreamRequest { Q = Q, T = 10.0, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 }, Render = new RenderFrame() }).Wait();
                    Check("render t going back raises", false, "no exception");
                }
                catch (AggregateException e)
                {
                    var ex = e.InnerException as ExoserveException;
                    Check("render t going back is a 422 saying t must increase", ex != null && ex.StatusCode == 422
                          && ex.Detail.Contains("t must increase"), e.InnerException.Message);
                }
                try
                {
                    stream.PlanAsync(new StreamRequest { Q = Q, T = 11.0, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 },
                                                         Render = new RenderFrame { HandAcceleration = new[] { double.NaN, 0, 0 } } }).Wait();
                    Check("render NaN raises", false, "no exception");
                }
                catch (AggregateException e)
                {
                    var ex = e.InnerException as ExoserveException;
                    Check("render NaN is a 422", ex != null && ex.StatusCode == 422, e.InnerException.Message);
                }
                var r3 = stream.PlanAsync(new StreamRequest { Q = Q, T = 12.0, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 }, Render = new RenderFrame { Restart = true } }).Result;
                Check("render restart opens it anew", r3.Render != null && r3.Render.Opened);
                var plain = stream.PlanAsync(new StreamRequest { Q = Q, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 } }).Result;
                Check("a message without render is planned as before", plain.Render == null && Close(plain.PressureA, plan.PressureA, 1e-9, 1e-9));
            }

            // PlanSession with RenderingSession: its stream messages carry t and render; the
            // answers are the session's (the first opened it, the later ones did not).
            using (var rendering = new PlanSession(client, new SessionOptions { RenderingSession = true, MaxRate = 3000 }))
            {
                var req = new StreamRequest { Q = Q, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 }, Objective = Objective.MinPressure };
                var until = DateTime.UtcNow.AddSeconds(60);
                while (rendering.Answered < 3 && DateTime.UtcNow < until)
                {
                    rendering.Tick(req);
                    System.Threading.Thread.Sleep(10);
                }
                var sent = rendering.LastSentJson ?? "";
                Check("PlanSession's rendering messages carry t and render", rendering.Rendering
                      && sent.StartsWith("{\"t\":") && sent.Contains("\"render\":{}"), sent);
                var last = rendering.LastAnswer as StreamAnswer;
                Check("PlanSession's rendering answers are the session's", rendering.Answered >= 3 && last != null
                      && last.Render != null && !last.Render.Opened && req.Render == null,
                      rendering.Answered + " answers; " + (rendering.LastError ?? ""));
            }

            // Ids: a string comes back as the same string; an integer as the integer.
            using (var stream = client.OpenStreamAsync().Result)
            {
                var s1 = stream.PlanAsync(new StreamRequest { Id = "frame-7", Q = Q, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 } }).Result;
                Check("string id echoed", s1.Id.HasValue && !s1.Id.Value.IsNumber && s1.Id.Value.Text == "frame-7");
                var s2 = stream.PlanAsync(new StreamRequest { Id = 1234567890123L, Q = Q, Target = new BandTarget { Anchor = anchorU, Stiffness = 90.0 } }).Result;
                Check("integer id echoed", s2.Id == 1234567890123L);
                var raw = stream.SendRawAsync("{\"id\": \"x\", \"q\": [0.7, 0.26]}").Result;
                var error = JsonConvert.DeserializeObject<StreamError>(raw);
                Check("StreamError reads a stream error", error.Id == "x" && error.StatusCode == 422
                      && error.Error != null && error.Error.Detail.Length > 0, raw);
            }

            // Enums on the wire: the contract's strings both ways; an unknown status reads Unknown.
            var wire = ExoserveClient.Serialize(new PlanRequest { Arm = Arm.Left, Objective = Objective.MinPressure, StiffnessModel = StiffnessModel.Joints, Q = Q, Target = new DirectionTarget { Direction = new[] { 0.0, 1, 0 }, Stiffness = 50, Along = Exoserve.Along.Motion } });
            Check("enums serialise as the contract's strings", wire.Contains("\"arm\":\"left\"") && wire.Contains("\"objective\":\"min_pressure\"")
                  && wire.Contains("\"stiffness_model\":\"joints\"") && wire.Contains("\"along\":\"motion\"") && wire.Contains("\"frame\":\"unity\""), wire);
            var future = JsonConvert.DeserializeObject<PlanResponse>("{\"status\": \"some_new_status\", \"stiffness_model\": \"full\"}");
            Check("an unknown status reads Unknown", future.Status == PlanStatus.Unknown && future.StiffnessModel == StiffnessModel.Full);
            var timedOut = JsonConvert.DeserializeObject<PlanResponse>("{\"status\": \"timed_out\", \"pressure_a\": [1, 2, 3, 4]}");
            Check("timed_out reads TimedOut", timedOut.Status == PlanStatus.TimedOut && timedOut.PressureA.Length == 4);
            var rateLimited = JsonConvert.DeserializeObject<PlanResponse>("{\"status\": \"rate_limited\"}");
            Check("rate_limited reads RateLimited", rateLimited.Status == PlanStatus.RateLimited);
            var capped = JsonConvert.DeserializeObject<PlanResponse>(
                "{\"status\": \"rate_limited\", \"uncapped_status\": \"saturated_high\"}");
            Check("uncapped_status reads SaturatedHigh", capped.UncappedStatus == PlanStatus.SaturatedHigh
                && rateLimited.UncappedStatus == null);
            var model2 = client.ModelAsync().Result;
            bool known = model2.Statuses.Keys.All(k => ContractEnumConverter.FromWire(typeof(PlanStatus), k) is PlanStatus
                                                   && (PlanStatus)ContractEnumConverter.FromWire(typeof(PlanStatus), k) != PlanStatus.Unknown);
            Check("every status of /v1/model is a PlanStatus", known, string.Join(",", model2.Statuses.Keys));
            Check("every objective of /v1/model is an Objective", model2.Objectives.All(k => (Objective)ContractEnumConverter.FromWire(typeof(Objective), k) != Objective.Unknown));
            Check("every stiffness model of /v1/model is a StiffnessModel", model2.StiffnessModels.All(k => (StiffnessModel)ContractEnumConverter.FromWire(typeof(StiffnessModel), k) != StiffnessModel.Unknown));

            // Ellipsoid.FromStiffness on a plan's K = the service's ellipsoid for the same pressures.
            var e1 = Ellipsoid.FromStiffness(plan.CartesianStiffness);
            var e2 = st.Ellipsoid;
            bool same = Close(e1.Stiffness, e2.Stiffness, 1e-6, 1e-6);
            for (int i = 0; i < 3; i++)
            {
                double dot = 0;
                for (int k = 0; k < 3; k++) dot += e1.Axes[i][k] * e2.Axes[i][k];
                same &= Math.Abs(Math.Abs(dot) - 1) < 1e-6;
            }
            Check("Ellipsoid.FromStiffness = /v1/stiffness's ellipsoid", same);
            Check("both ellipsoids are right-handed", Det(e1.Axes) > 0.999999 && Det(e2.Axes) > 0.999999);
            var qa = Ellipsoid.Quaternion(e2.Axes);
            Check("the quaternion of the axes rotates x, y, z onto them",
                  Close(Rotate(qa, new[] { 1.0, 0, 0 }), e2.Axes[0], 1e-9, 1e-9) && Close(Rotate(qa, new[] { 0, 1.0, 0 }), e2.Axes[1], 1e-9, 1e-9)
                  && Close(Rotate(qa, new[] { 0, 0, 1.0 }), e2.Axes[2], 1e-9, 1e-9));

            // RateLimitedLog on a clock of our own: one line per key per interval, with a count.
            double now = 0;
            var lines = new List<string>();
            var log = new RateLimitedLog(lines.Add, 5.0, () => now);
            for (int i = 0; i < 5; i++, now += 1) log.Write("link", "down");
            log.Write("other", "refused");
            now = 5.5;
            log.Write("link", "down");
            Check("RateLimitedLog holds back and counts", lines.Count == 3 && lines[0] == "down" && lines[1] == "refused"
                  && lines[2] == "down (4 more like this in the last 5.5 s)" && log.Suppressed == 4,
                  string.Join(" | ", lines));

            // Cancellation: a cancelled token ends the call with OperationCanceledException.
            using (var cts = new System.Threading.CancellationTokenSource())
            {
                cts.Cancel();
                try
                {
                    client.HealthAsync(cts.Token).Wait();
                    Check("a cancelled call is cancelled", false, "it answered");
                }
                catch (AggregateException e)
                {
                    Check("a cancelled call is cancelled", e.InnerException is OperationCanceledException, e.InnerException.GetType().Name);
                }
            }
        }
    }

    static double Det(double[][] a)
    {
        return a[0][0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1]) - a[0][1] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
               + a[0][2] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]);
    }

    /// <summary>q v q* with q = (x, y, z, w), written out from the Hamilton product.</summary>
    static double[] Rotate(double[] q, double[] v)
    {
        double x = q[0], y = q[1], z = q[2], w = q[3];
        var r = new double[3][] {
            new[] { 1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w) },
            new[] { 2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w) },
            new[] { 2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y) } };
        return new[] { r[0][0] * v[0] + r[0][1] * v[1] + r[0][2] * v[2], r[1][0] * v[0] + r[1][1] * v[1] + r[1][2] * v[2],
                       r[2][0] * v[0] + r[2][1] * v[1] + r[2][2] * v[2] };
    }
}