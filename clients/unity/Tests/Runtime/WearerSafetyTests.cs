// What keeps a wearer safe when the session's inputs go wrong: an answer outside the supply
// range, settings edited while the session runs, a clock that reads NaN or goes back, a stream
// that opens after Dispose; and the client's own checks (URL, timeout, key, answers that are not
// exoserve's JSON, the caller's request left as it was). Plain C#, on the rig's clock and
// transport: no service, no wall clock except where the session's own Stopwatch is the subject.
using System;
using System.Diagnostics;
using System.Threading;
using NUnit.Framework;

namespace Exoserve.Tests
{
    [TestFixture]
    public class SupplyRangeTests
    {
        static readonly double[] P = { 100, 100, 100, 100 };

        internal static PlanRequest Request()
        {
            return new PlanRequest
            {
                Q = new[] { 0.7, 0.26, 0.78, 0.17 },
                Target = new BandTarget { Anchor = new[] { 0.25, -0.75, 0.35 }, Stiffness = 90 },
                Objective = Objective.MinPressure,
            };
        }

        [Test]
        public void AnAnswerOutsideTheSupplyRangeIsNotCommanded()
        {
            foreach (var bad in new[] { 650.0, -5.0 })
            {
                using (var r = new TestRig())
                {
                    for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(P, P, 0.01);
                    Assert.AreEqual(CommandKind.Plan, r.Read());
                    var far = new[] { 100, bad, 100, 100 };
                    r.Step(far, P, 0.01);
                    r.Read();
                    Assert.AreEqual(100.0, r.A[1], 0.0, bad + " kPa: the plan before is kept");
                    StringAssert.Contains("supply range", r.Session.LastError);
                    StringAssert.Contains("pressure_a[1]", r.Session.LastError);
                    Assert.AreEqual(100.0, r.Session.CommandPlan.PressureA[1], 0.0);
                }
            }
        }

        [Test]
        public void TheSupplyRangeIsTheServicesWhenNotSet()
        {
            // (TestRig gives a rig with MaxRate the packaged supply: this session is made by hand)
            var http = new TestTransport();
            double now = 0;
            var client = new ExoserveClient("http://test.invalid", null, 0.5, http);
            var options = new SessionOptions { MaxRate = 3000, UseStream = false };
            using (var session = new PlanSession(client, options, null, () => now))
            {
                var request = Request();
                session.Tick(request);
                StringAssert.EndsWith("/v1/model", http.Last.Url, "the supply first, though the rate is set");
                http.Last.Answer("{\"actuator\": {\"valve_max_rate\": 9.0, \"pressure_min\": 0.0, \"pressure_max\": 400.0}}");
                now += 0.01;
                session.Tick(request);
                Assert.AreEqual(3000.0, session.MaxRate, 0.0, "the rate set in the settings wins");
                StringAssert.EndsWith("/v1/plan", http.Last.Url);
                http.Last.Answer(TestRig.Answer("ok", new[] { 450.0, 10, 10, 10 }, P));
                now += 0.01;
                session.Tick(request);
                StringAssert.Contains("0-400 kPa", session.LastError, "above the service's 400 kPa supply");
                Assert.IsNull(session.CommandPlan);
            }
            var bare = new TestTransport();
            using (var session = new PlanSession(new ExoserveClient("http://test.invalid", null, 0.5, bare),
                                                 new SessionOptions { MaxRate = 3000, UseStream = false }, null, () => now))
            {
                var request = Request();
                session.Tick(request);
                bare.Last.Answer("{\"actuator\": {\"valve_max_rate\": 3000.0}}");
                now += 0.01;
                session.Tick(request);
                StringAssert.Contains("PressureMax", session.LastError, "a model without a supply range: say what to set");
                Assert.AreEqual(1, bare.Sent.Count, "and no plan goes out");
            }
        }
    }

    [TestFixture]
    public class LiveSettingsTests
    {
        static readonly double[] P = { 400, 400, 400, 400 };

        [Test]
        public void SettingsEditedWhileTheSessionRunsChangeNothing()
        {
            var options = new SessionOptions { MaxRate = 3000, PressureMax = 600, SafeRampKPaPerSecond = 300 };
            using (var r = new TestRig(options))
            {
                for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(P, P, 0.01);
                Assert.AreEqual(CommandKind.Plan, r.Read());
                options.SafePressure = double.NaN;   // an inspector, a script
                options.SafeRampKPaPerSecond = 0;
                options.StaleAfterSeconds = double.PositiveInfinity;
                options.SafeAfterSeconds = double.PositiveInfinity;
                r.Session.Tick(r.Request);  // never answered
                r.Now += 0.6;
                Assert.AreEqual(CommandKind.Safe, r.Read(), "still Safe after 0.5 s");
                r.Now += 2.0;
                r.Read();
                for (int i = 0; i < 4; i++)
                {
                    Assert.AreEqual(0.0, r.A[i], 0.0, "down to the SafePressure it was made with, at its ramp");
                    Assert.AreEqual(0.0, r.B[i], 0.0);
                }
            }
        }

        [Test]
        public void RampsAndRangesThatCannotReachSafeAreRefusedWhenTheSessionIsMade()
        {
            var client = new ExoserveClient("http://test.invalid", null, 0.5, new TestTransport());
            foreach (var bad in new[]
                     {
                         new SessionOptions { SafeRampKPaPerSecond = 0 },
                         new SessionOptions { SafeRampKPaPerSecond = double.NaN },
                         new SessionOptions { SafeRampKPaPerSecond = -300 },
                         new SessionOptions { SafeRampKPaPerSecond = double.PositiveInfinity },
                         new SessionOptions { SafePressure = -1 },
                         new SessionOptions { PressureMax = double.NaN },
                         new SessionOptions { PressureMax = 100, SafePressure = 200 },
                         new SessionOptions { ReconnectMinSeconds = double.PositiveInfinity, ReconnectMaxSeconds = double.PositiveInfinity },
                         // finite, but no safety rule left: a ramp that takes years, a plan held a day
                         new SessionOptions { SafeRampKPaPerSecond = 1e-9 },
                         new SessionOptions { SafeRampKPaPerSecond = 50 },
                         new SessionOptions { SafeAfterSeconds = 1e9 },
                         new SessionOptions { ReconnectMaxSeconds = 1e300 },
                     })
            {
                var e = Assert.Throws<ArgumentOutOfRangeException>(() => new PlanSession(client, bad));
                StringAssert.Contains("must", e.Message, "the message says what to change");
            }
            Assert.Throws<ArgumentNullException>(() => new PlanSession(null));
            Assert.DoesNotThrow(() => new PlanSession(client, new SessionOptions { SafeRampKPaPerSecond = 60, SafeAfterSeconds = 10 }));
        }

        [Test]
        public void ASafePressureOutsideTheServicesSupplyStopsThePlansAndIsHeldInside()
        {
            var http = new TestTransport();
            double now = 0;
            var client = new ExoserveClient("http://test.invalid", null, 0.5, http);
            using (var session = new PlanSession(client, new SessionOptions { SafePressure = 700, UseStream = false }, null, () => now))
            {
                var a = new double[4];
                var b = new double[4];
                session.Tick(SupplyRangeTests.Request());
                http.Last.Answer("{\"actuator\": {\"valve_max_rate\": 3000.0, \"pressure_min\": 0.0, \"pressure_max\": 600.0}}");
                for (int i = 0; i < 5; i++)
                {
                    now += 0.01;
                    session.Tick(SupplyRangeTests.Request());
                }
                Assert.AreEqual(1, http.Sent.Count, "no plan is asked for");
                StringAssert.Contains("SafePressure (700 kPa) is outside", session.LastError);
                Assert.AreEqual(ConnectionState.Refused, session.State, "refused, not a link down");
                now += 10;
                Assert.AreEqual(CommandKind.Safe, session.ReadCommand(a, b));
                Assert.AreEqual(600.0, a[0], 0.0, "the safe command held inside the supply");
            }
        }

        [Test]
        public void ARampTooSlowForTheServicesSupplyIsRefusedOnceItIsKnown()
        {
            // 60 kPa/s crosses the assumed 600 kPa in 10 s, but a 2000 kPa supply in 33 s
            var http = new TestTransport();
            double now = 0;
            var client = new ExoserveClient("http://test.invalid", null, 0.5, http);
            using (var session = new PlanSession(client, new SessionOptions { SafeRampKPaPerSecond = 60, UseStream = false },
                                                 null, () => now))
            {
                session.Tick(SupplyRangeTests.Request());
                http.Last.Answer("{\"actuator\": {\"valve_max_rate\": 3000.0, \"pressure_min\": 0.0, \"pressure_max\": 2000.0}}");
                now += 0.01;
                session.Tick(SupplyRangeTests.Request());
                Assert.AreEqual(1, http.Sent.Count, "no plan is asked for");
                StringAssert.Contains("at least 200 kPa/s", session.LastError);
                Assert.AreEqual(ConnectionState.Refused, session.State);
            }
            Assert.AreEqual(1, SettingsCheck.SessionProblems(new SessionOptions { MaxRate = 1, PressureMax = 600 }).Count,
                            "a MaxRate of 1 kPa/s caps the ramp at it");
        }

        [Test]
        public void TheCommandsArraysAreCopies()
        {
            var p = new double[] { 100, 100, 100, 100 };
            using (var r = new TestRig())
            {
                for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(p, p, 0.01);
                r.Session.PressureA[1] = 1e6;
                r.Session.PressureB[2] = double.NaN;
                r.Now += 0.01;
                r.Read();
                Assert.AreEqual(100.0, r.A[1], 0.0, "writing into PressureA changes nothing commanded");
                Assert.AreEqual(100.0, r.B[2], 0.0);
            }
        }

        [Test]
        public void ChangingTheAnswersArraysChangesNothingCommanded()
        {
            var p = new double[] { 100, 100, 100, 100 };
            using (var r = new TestRig())
            {
                for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(p, p, 0.01);
                Assert.AreEqual(CommandKind.Plan, r.Read());
                r.Session.LastAnswer.PressureA[0] = double.NaN;  // the caller's object
                r.Session.CommandPlan.PressureB[1] = 1e6;
                r.Now += 0.01;
                Assert.AreEqual(CommandKind.Plan, r.Read());
                Assert.AreEqual(100.0, r.A[0], 0.0);
                Assert.AreEqual(100.0, r.B[1], 0.0);
            }
        }
    }

    [TestFixture]
    public class ClockTests
    {
        static readonly double[] P = { 100, 100, 100, 100 };

        [Test]
        public void AClockThatReadsNaNOrGoesBackIsReplacedByTheSessionsOwn()
        {
            foreach (var broken in new[] { double.NaN, double.PositiveInfinity, -1.0 })
            {
                using (var r = new TestRig())
                {
                    r.Now = 10;
                    for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(P, P, 0.01);
                    Assert.AreEqual(CommandKind.Plan, r.Read());
                    r.Now = broken;
                    r.Session.Tick(r.Request);  // goes out, never answered
                    StringAssert.Contains("Stopwatch", r.Session.ClockProblem, broken.ToString());
                    StringAssert.Contains("Stopwatch", r.Session.LastError);
                    r.Read();
                    for (int i = 0; i < 4; i++) Assert.AreEqual(100.0, r.A[i], 0.0, "no step, no NaN");
                    // The plan still ages: Safe within a generous wait on the session's own clock.
                    var wait = Stopwatch.StartNew();
                    while (r.Read() != CommandKind.Safe && wait.Elapsed.TotalSeconds < 30) Thread.Sleep(10);
                    Assert.AreEqual(CommandKind.Safe, r.Read(), broken + ": the plan aged to Safe on the session's clock");
                    for (int i = 0; i < 4; i++)
                        Assert.IsFalse(double.IsNaN(r.A[i]) || double.IsNaN(r.B[i]), "no NaN pressure");
                }
            }
        }
    }

    [TestFixture]
    public class ClockFallbackTests
    {
        static readonly double[] P = { 100, 100, 100, 100 };

        [Test]
        public void TheTimeBeforeABadReadingIsNotLost()
        {
            using (var r = new TestRig())
            {
                for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(P, P, 0.01);
                Assert.AreEqual(CommandKind.Plan, r.Read());
                r.Session.Tick(r.Request);  // goes out, never answered
                Thread.Sleep(700);          // real time passes unread (past SafeAfterSeconds, 0.5 s)
                r.Now = double.NaN;
                Assert.AreEqual(CommandKind.Safe, r.Read(), "the 0.7 s before the bad reading count: not a fresh Plan");
            }
        }

        [Test]
        public void AClockSlewedBackALittleIsHeldNotReplaced()
        {
            using (var r = new TestRig())
            {
                r.Now = 5.0;
                r.Read();
                r.Now = 5.0 - 0.5e-3;
                r.Read();
                Assert.IsNull(r.Session.ClockProblem, "0.5 ms back: held");
                r.Now = 5.0 - 0.5;
                r.Read();
                StringAssert.Contains("back by more than", r.Session.ClockProblem);
            }
        }

        [Test]
        public void AHeldClockDoesNotResetTheTimeTheFallbackCounts()
        {
            using (var r = new TestRig())
            {
                for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(P, P, 0.01);
                r.Session.Tick(r.Request);  // goes out, never answered
                double held = r.Now - 0.5e-3;  // within ClockSlack: held, read again and again
                var wait = Stopwatch.StartNew();
                while (wait.Elapsed.TotalSeconds < 0.7)
                {
                    r.Now = held;
                    r.Read();
                    Thread.Sleep(5);
                }
                r.Now = double.NaN;
                Assert.AreEqual(CommandKind.Safe, r.Read(), "the 0.7 s of held readings count: not a fresh Plan");
            }
        }

        [Test]
        public void TIncreasesAtAClocksLargestReadings()
        {
            var socket = new TestSocket();
            socket.Opened.SetResult(true);
            double now = 1e12;
            var client = new ExoserveClient("http://test.invalid", null, 0.5, new TestTransport(), () => socket);
            using (var session = new PlanSession(client, new SessionOptions { MaxRate = 3000, PressureMax = 600 }, null, () => now))
            {
                for (int i = 0; i < 6; i++) session.Tick(SupplyRangeTests.Request());  // the clock held
                var ts = new System.Collections.Generic.List<double>();
                foreach (var m in socket.Messages)
                    ts.Add(Newtonsoft.Json.Linq.JObject.Parse(m)["t"].ToObject<double>());
                Assert.GreaterOrEqual(ts.Count, 2);
                for (int i = 1; i < ts.Count; i++) Assert.Greater(ts[i], ts[i - 1], "t must increase (a 422 otherwise)");
            }
        }

        [Test]
        public void TheClockProblemStaysInLastErrorUntilAnotherError()
        {
            using (var r = new TestRig())
            {
                r.Session.Tick(r.Request);
                r.Now = double.NaN;
                r.Http.Last.Answer(TestRig.Answer("ok", P, P));
                r.Session.Tick(r.Request);  // collects an answer, which clears the last failure
                StringAssert.Contains("Stopwatch", r.Session.LastError);
            }
        }
    }

    [TestFixture]
    public class StreamLifetimeTests
    {
        [Test]
        public void AStreamThatOpensAfterDisposeIsClosed()
        {
            var socket = new TestSocket();
            double now = 0;
            var client = new ExoserveClient("http://test.invalid", null, 0.5, new TestTransport(), () => socket);
            var session = new PlanSession(client, new SessionOptions { MaxRate = 3000, PressureMax = 600 }, null, () => now);
            session.Tick(SupplyRangeTests.Request());
            Assert.IsNotNull(socket.Uri, "the stream is opening");
            session.Dispose();
            socket.Opened.SetResult(true);
            Assert.IsTrue(socket.Disposed, "opened after Dispose: closed at once, not left open");
        }

        [Test]
        public void TheStreamsUrlIsWsOrWssWhateverTheSchemesCase()
        {
            foreach (var pair in new[]
                     {
                         new[] { "HTTP://Example.test:8000/", "ws://example.test:8000/v1/plan/stream" },
                         new[] { "https://example.test/exo", "wss://example.test/exo/v1/plan/stream" },
                     })
            {
                var socket = new TestSocket();
                socket.Opened.SetResult(true);
                var client = new ExoserveClient(pair[0], null, 0.5, new TestTransport(), () => socket);
                client.OpenStreamAsync().Wait();
                Assert.AreEqual(pair[1], socket.Uri.ToString(), pair[0]);
            }
        }

        [Test]
        public void PlanAsyncNumbersTheMessageButLeavesTheCallersRequestAsItWas()
        {
            var socket = new TestSocket();
            socket.Opened.SetResult(true);
            var client = new ExoserveClient("http://test.invalid", null, 0.5, new TestTransport(), () => socket);
            var stream = client.OpenStreamAsync().Result;
            var request = new StreamRequest { Q = new[] { 0.7, 0.26, 0.78, 0.17 } };
            stream.PlanAsync(request).Wait();
            stream.PlanAsync(request).Wait();
            Assert.IsNull(request.Id, "the caller's request keeps no id of the stream's");
            StringAssert.Contains("\"id\":1", socket.Messages[0]);
            StringAssert.Contains("\"id\":2", socket.Messages[1]);
        }

        [Test]
        public void AnAnswerThatIsNotExoservesJsonIsALinkFailureThatSaysWhatCame()
        {
            var socket = new TestSocket { Reply = "<html>502 Bad Gateway</html>" };
            socket.Opened.SetResult(true);
            var client = new ExoserveClient("http://test.invalid", null, 0.5, new TestTransport(), () => socket);
            var stream = client.OpenStreamAsync().Result;
            var e = Assert.Throws<AggregateException>(() => stream.PlanJsonAsync("{}").Wait()).InnerException as ExoserveException;
            Assert.IsNotNull(e);
            Assert.AreEqual(0, e.StatusCode);
            StringAssert.Contains("502 Bad Gateway", e.Detail);
            var http = new TestTransport();
            var overHttp = new ExoserveClient("http://test.invalid", null, 0.5, http);
            var task = overHttp.HealthAsync();
            http.Last.Answer("<html>502 Bad Gateway</html>");
            var h = Assert.Throws<AggregateException>(() => task.Wait()).InnerException as ExoserveException;
            Assert.IsNotNull(h, "an ExoserveException, not Newtonsoft's");
            StringAssert.Contains("not exoserve's JSON", h.Detail);
            socket.Reply = "{\"error\": null}";
            var nullError = Assert.Throws<AggregateException>(() => stream.PlanJsonAsync("{}").Wait()).InnerException as ExoserveException;
            Assert.AreEqual(0, nullError.StatusCode, "an error that is not an object: unreadable, not a refusal");
        }

        [Test]
        public void TheClientChecksItsSettingsWhenItIsMade()
        {
            foreach (var url in new[] { null, "", "127.0.0.1:8000", "ftp://h", "http://h:8000/?x=1" })
                Assert.Throws<ArgumentException>(() => new ExoserveClient(url, null, 0.5, new TestTransport()), url);
            foreach (var timeout in new[] { 0.0, -1, double.NaN, double.PositiveInfinity })
                Assert.Throws<ArgumentOutOfRangeException>(() => new ExoserveClient("http://h", null, timeout, new TestTransport()));
            Assert.Throws<ArgumentException>(() => new ExoserveClient("http://h", "key\r\nX-Other: 1", 0.5, new TestTransport()));
            Assert.AreEqual("http://h:8000", new ExoserveClient("HTTP://H:8000/", null, 0.5, new TestTransport()).BaseUrl);
            // the settings asset's check says the same before a client is made
            Assert.AreEqual(1, SettingsCheck.Problems("http://h:8000/?x=1", 0.5, 0, new SessionOptions()).Count);
            Assert.AreEqual(1, SettingsCheck.Problems("http://h:8000", 1e12, 0, new SessionOptions()).Count);
            Assert.AreEqual(1, SettingsCheck.Problems("http://h:8000", 0.5, 0, new SessionOptions(), "k\ney").Count);
            Assert.AreEqual(0, SettingsCheck.Problems("http://h:8000", 0.5, 0, new SessionOptions(), "k\u00e9y &=?").Count);
        }
    }

    [TestFixture]
    public class GuidedExerciseTests
    {
        static TrajectoryResponse Guide(double[] t, int commands)
        {
            var answer = new TrajectoryResponse { Guide = new GuideAnswer { T = new System.Collections.Generic.List<double>(t) } };
            answer.Guide.CommandA = new System.Collections.Generic.List<double[]>();
            answer.Guide.CommandB = new System.Collections.Generic.List<double[]>();
            for (int i = 0; i < commands; i++)
            {
                answer.Guide.CommandA.Add(new double[] { 100, 100, 100, 100 });
                answer.Guide.CommandB.Add(new double[] { 200, 200, 200, 200 });
            }
            return answer;
        }

        [Test]
        public void AGuideThatCannotBePlayedBackIsRefused()
        {
            var good = new GuidedExercise(Guide(new[] { 0.0, 0.1, 0.2 }, 3));
            var a = new double[4];
            var b = new double[4];
            good.CommandAt(0.15, a, b);
            Assert.AreEqual(100.0, a[0], 0.0);
            Assert.Throws<InvalidOperationException>(() => new GuidedExercise(Guide(new[] { 0.0, 0.1, 0.2 }, 2)), "a command short");
            Assert.Throws<InvalidOperationException>(() => new GuidedExercise(Guide(new[] { 0.0, 0.2, 0.1 }, 3)), "out of order");
            Assert.Throws<InvalidOperationException>(() => new GuidedExercise(Guide(new[] { 0.0, double.NaN, 0.2 }, 3)), "NaN time");
            var nan = Guide(new[] { 0.0, 0.1, 0.2 }, 3);
            nan.Guide.CommandB[1][2] = double.NaN;
            Assert.Throws<InvalidOperationException>(() => new GuidedExercise(nan), "a NaN pressure");
            Assert.Throws<ArgumentException>(() => good.CommandAt(0.1, new double[3], b));
        }
    }

    /// <summary>A rendering session's valve lead: bounded by the valves' modelled pressure, not
    /// cut to MaxRate x the frame's time on the command (RenderingLead, ValveTimeConstant).</summary>
    [TestFixture]
    public class RenderingLeadTests
    {
        const double Rate = 3000, Tau = 0.03, Dt = 0.011;

        sealed class LeadRig : IDisposable
        {
            public double Now;
            public readonly TestSocket Socket = new TestSocket();
            public readonly TestTransport Http = new TestTransport();
            public readonly PlanSession Session;
            public readonly double[] A = new double[4], B = new double[4], ModelA = new double[4], ModelB = new double[4];

            public LeadRig(bool lead = true, double tau = Tau)
            {
                Socket.Opened.SetResult(true);
                var client = new ExoserveClient("http://test.invalid", null, 0.5, Http, () => Socket);
                var options = new SessionOptions
                {
                    MaxRate = Rate, PressureMax = 600, ValveTimeConstant = tau, RenderingSession = true, RenderingLead = lead,
                };
                Session = new PlanSession(client, options, null, () => Now);
            }

            /// <summary>Answer every message with (a, b) from now on, move the clock dt [s] and
            /// tick on both sides of it; the command and the valves' model then.</summary>
            public CommandKind Frame(double[] a, double[] b, double dt)
            {
                Socket.Reply = TestRig.Answer("ok", a, b);
                Session.Tick(SupplyRangeTests.Request());
                Now += dt;
                Session.Tick(SupplyRangeTests.Request());
                Session.ReadValveModel(ModelA, ModelB);
                return Session.ReadCommand(A, B);
            }

            public CommandKind Read(PlanSession session) { return session.ReadCommand(A, B); }

            public void Dispose() { Session.Dispose(); }
        }

        static double[] Four(double x) { return new[] { x, x, x, x }; }

        static void Settle(LeadRig r, double p)
        {
            for (int i = 0; i < 400; i++) r.Frame(Four(p), Four(p), Dt);
            Assert.AreEqual(CommandKind.Plan, r.Frame(Four(p), Four(p), Dt));
            Assert.AreEqual(p, r.ModelA[0], 1e-6, "held: the valves' model has reached the plan");
        }

        [Test]
        public void ValveAfterAgreesWithTheValvesLawIntegratedInSmallSteps()
        {
            foreach (var c in new[] { 0.0, 60.0, 95.0, 400.0, 600.0 })
            {
                foreach (var dt in new[] { 0.001, 0.011, 0.05 })
                {
                    double p = 100, steps = 20000, h = dt / steps;
                    for (int k = 0; k < steps; k++) p += h * Math.Max(-Rate, Math.Min(Rate, (c - p) / Tau));
                    Assert.AreEqual(p, PlanSession.ValveAfter(100, c, dt, Tau, Rate), 0.02, "command " + c + " kPa over " + dt + " s");
                }
            }
        }

        [Test]
        public void ALeadThatStepsFurtherThanMaxRateTimesTheFramePassesAsItIs()
        {
            using (var r = new LeadRig())
            {
                Settle(r, 200);
                double span = Rate * Tau;  // 90 kPa
                for (int k = 0; k < 30; k++)
                {
                    // as the service leads: from the valves' state at the frame (the model moved
                    // over dt under the command before)
                    var lead = new double[4];
                    for (int i = 0; i < 4; i++)
                        lead[i] = PlanSession.ValveAfter(r.ModelA[i], r.A[i], Dt, Tau, Rate) + span * (k % 2 == 0 ? 0.6 : -0.3);
                    double[] before = (double[])r.A.Clone(), modelBefore = (double[])r.ModelA.Clone();
                    Assert.AreEqual(CommandKind.Plan, r.Frame(lead, lead, Dt), "frame " + k);
                    for (int i = 0; i < 4; i++)
                    {
                        Assert.AreEqual(PlanSession.ValveAfter(modelBefore[i], before[i], Dt, Tau, Rate), r.ModelA[i], 1e-12,
                                        "the model advanced under the command before");
                        Assert.AreEqual(lead[i], r.A[i], 0.0, "the lead, as the service answered it");
                        Assert.LessOrEqual(Math.Abs(r.ModelA[i] - modelBefore[i]), Rate * Dt + 1e-9, "the pressure within MaxRate");
                    }
                    Assert.Greater(Math.Abs(r.A[0] - before[0]), Rate * Dt, "a step beyond MaxRate x dt: the case at issue");
                }
            }
        }

        [Test]
        public void AFarAnswerIsApproachedWithThePressureAtMaxRateAndTheCommandWithinTheLeadsReach()
        {
            using (var r = new LeadRig())
            {
                Settle(r, 100);
                double span = Rate * Tau;
                bool slewed = false;
                for (int k = 0; k < 200; k++)
                {
                    double[] modelBefore = (double[])r.ModelA.Clone();
                    var kind = r.Frame(Four(600), Four(600), Dt);
                    slewed |= kind == CommandKind.Slewing;
                    for (int i = 0; i < 4; i++)
                    {
                        Assert.LessOrEqual(r.ModelA[i] - modelBefore[i], Rate * Dt + 1e-9, "the pressure within MaxRate");
                        Assert.LessOrEqual(r.A[i] - r.ModelA[i], span + 1e-9, "the command within MaxRate x tau of it");
                    }
                    if (kind == CommandKind.Plan) break;
                }
                Assert.IsTrue(slewed, "500 kPa away: Slewing first");
                Assert.AreEqual(CommandKind.Plan, r.Session.Command);
                Assert.AreEqual(600.0, r.A[0], 0.0);
            }
        }

        [Test]
        public void ACommandStepsAtMostMaxRateTimesDtPlusTwoTauAndNotWithoutTime()
        {
            using (var r = new LeadRig())
            {
                Settle(r, 200);
                double[] before = (double[])r.A.Clone();
                // a service that alternates the supply's ends every millisecond
                for (int k = 0; k < 200; k++)
                {
                    double p = k % 2 == 0 ? 600 : 0;
                    r.Frame(Four(p), Four(p), 0.001);
                    for (int i = 0; i < 4; i++)
                    {
                        Assert.LessOrEqual(Math.Abs(r.A[i] - before[i]), Rate * (0.001 + 2 * Tau) + 1e-9, "frame " + k);
                        Assert.LessOrEqual(Math.Abs(r.A[i] - r.ModelA[i]), Rate * Tau + 1e-9, "within the lead's reach");
                    }
                    before = (double[])r.A.Clone();
                }
                // no time: no motion, whatever was answered
                r.Socket.Reply = TestRig.Answer("ok", Four(600), Four(600));
                r.Session.Tick(SupplyRangeTests.Request());
                r.Session.Tick(SupplyRangeTests.Request());
                r.Session.ReadCommand(r.A, r.B);
                Assert.AreEqual(before[0], r.A[0], 0.0);
            }
        }

        [Test]
        public void HoldKeepsTheLeadsBoundAndAFreshPlanAfterItDoesNotSnapBack()
        {
            using (var r = new LeadRig())
            {
                Settle(r, 200);
                r.Frame(Four(600), Four(600), Dt);  // far: led toward, within the reach
                double span = Rate * Tau;
                // no answers for longer than StaleAfterSeconds: Hold, the command still within the reach
                r.Socket.Reply = "{\"status\": \"ok\"}";  // (no pressures: not commanded)
                double[] before = (double[])r.A.Clone();
                for (int k = 0; k < 30; k++)
                {
                    r.Now += 0.01;
                    var kind = r.Session.ReadCommand(r.A, r.B);
                    r.Session.ReadValveModel(r.ModelA, r.ModelB);
                    for (int i = 0; i < 4; i++)
                    {
                        Assert.LessOrEqual(Math.Abs(r.A[i] - r.ModelA[i]), span + 1e-9, kind + " read " + k);
                        Assert.LessOrEqual(Math.Abs(r.A[i] - before[i]), Rate * (0.01 + 2 * Tau) + 1e-9);
                    }
                    before = (double[])r.A.Clone();
                }
                Assert.AreEqual(CommandKind.Hold, r.Session.Command);
                var fresh = Four(r.ModelA[0] - 0.5 * span);
                r.Frame(fresh, fresh, Dt);
                for (int i = 0; i < 4; i++)
                    Assert.LessOrEqual(Math.Abs(r.A[i] - before[i]), Rate * (Dt + 2 * Tau) + 1e-9, "no snap back");
            }
        }

        [Test]
        public void HoldGoesToThePlanTheHeldLeadLedToNotTheLead()
        {
            foreach (bool lead in new[] { true, false })
            {
                using (var r = new LeadRig(lead))
                {
                    Settle(r, 200);
                    // a lead 40 kPa past the plan it leads to (250 kPa), then no answers
                    r.Socket.Reply = "{\"status\": \"ok\", \"pressure_a\": [290, 290, 290, 290], \"pressure_b\": [290, 290, 290, 290], "
                                     + "\"render\": {\"plan_pressure_a\": [250, 250, 250, 250], \"plan_pressure_b\": [250, 250, 250, 250]}}";
                    r.Session.Tick(SupplyRangeTests.Request());
                    r.Now += Dt;
                    r.Session.Tick(SupplyRangeTests.Request());
                    Assert.AreEqual(290.0, r.Session.CommandPlan.PressureA[0], 0.0);
                    r.Socket.Reply = "{\"status\": \"ok\"}";  // (no pressures: not commanded)
                    for (int k = 0; k < 40; k++)
                    {
                        r.Now += 0.01;
                        r.Read(r.Session);
                    }
                    Assert.AreEqual(CommandKind.Hold, r.Session.Command, "lead " + lead);
                    Assert.AreEqual(250.0, r.A[0], 1e-9, "held at the plan led to, lead " + lead);
                }
            }
        }

        [Test]
        public void LeavingSafeIntoHoldRampsGentlyAllTheWayToThePlanLedTo()
        {
            // From Safe, one answer (a lead at 200 kPa toward a plan at 300), then no answers:
            // Plan, then Hold, the command on the gentle ramp toward the plan led to. The ramp
            // ends only near where Hold goes (it ended near the lead, 130 kPa short, and the
            // lead's bound then stepped 75 kPa in one read).
            foreach (bool lead in new[] { true, false })
            {
                using (var r = new LeadRig(lead))
                {
                    var options = new SessionOptions();
                    double gentle = options.SafeRampKPaPerSecond * Dt;
                    r.Socket.Reply = "{\"status\": \"ok\", \"pressure_a\": [200, 200, 200, 200], \"pressure_b\": [200, 200, 200, 200], "
                                     + "\"render\": {\"plan_pressure_a\": [300, 300, 300, 300], \"plan_pressure_b\": [300, 300, 300, 300]}}";
                    r.Read(r.Session);
                    double before = r.A[0];
                    for (int k = 0; k < 20 && r.Session.CommandPlan == null; k++)
                    {
                        r.Session.Tick(SupplyRangeTests.Request());  // connects, asks, collects
                        r.Now += Dt;
                        r.Read(r.Session);
                        Assert.LessOrEqual(Math.Abs(r.A[0] - before), gentle + 1e-9, "opening, read " + k);
                        before = r.A[0];
                    }
                    Assert.AreEqual(200.0, r.Session.CommandPlan.PressureA[0], 0.0);
                    r.Socket.Reply = "{\"status\": \"ok\"}";  // (no pressures: not commanded)
                    bool held = false;
                    for (int k = 0; k < 60; k++)
                    {
                        r.Now += Dt;
                        var kind = r.Read(r.Session);
                        held |= kind == CommandKind.Hold;
                        // gentle until within one frame of MaxRate of the plan led to, then MaxRate
                        double allowed = Math.Abs(before - 300) > Rate * Dt ? gentle : Rate * Dt;
                        Assert.LessOrEqual(Math.Abs(r.A[0] - before), allowed + 1e-9, kind + " read " + k + ", lead " + lead);
                        before = r.A[0];
                    }
                    Assert.IsTrue(held, "the answer aged into Hold");
                }
            }
        }

        [Test]
        public void ACallersRenderIsNotSentOutsideARenderingSession()
        {
            // Over the stream without RenderingSession, a caller's Render would open a rendering
            // session the client does not bound as one; over HTTP /v1/plan refuses it. Neither
            // sends it; the caller's object keeps it; the log says why, once.
            foreach (bool stream in new[] { true, false })
            {
                var socket = new TestSocket();
                socket.Opened.SetResult(true);
                var http = new TestTransport();
                var client = new ExoserveClient("http://test.invalid", null, 0.5, http, () => socket);
                var options = new SessionOptions { MaxRate = Rate, PressureMax = 600, UseStream = stream, RenderingSession = !stream };
                var lines = new System.Collections.Generic.List<string>();
                double now = 0;
                using (var session = new PlanSession(client, options, lines.Add, () => now))
                {
                    var intent = new RenderFrame { HandAcceleration = new[] { 0.0, 0.0, 1.0 } };
                    var request = new StreamRequest
                    {
                        Q = new[] { 0.7, 0.26, 0.78, 0.17 },
                        Target = new BandTarget { Anchor = new[] { 0.25, -0.75, 0.35 }, Stiffness = 90 },
                        Objective = Objective.MinPressure,
                        Render = intent,
                    };
                    for (int k = 0; k < 10; k++)
                    {
                        session.Tick(request);
                        now += Dt;
                        if (!stream && http.Sent.Count > 0 && !http.Last.Done.Task.IsCompleted)
                            http.Last.Answer(TestRig.Answer("ok", Four(100), Four(100)));
                    }
                    var sent = stream ? socket.Messages : http.Sent.ConvertAll(e => e.Body);
                    Assert.Greater(sent.Count, 1, "stream " + stream);
                    foreach (var text in sent)
                    {
                        Assert.IsFalse(text.Contains("\"render\""), text);
                        Assert.IsTrue(text.Contains("\"q\""), text);
                    }
                    Assert.AreSame(intent, request.Render, "the caller's request as it was");
                    Assert.AreEqual(1, lines.FindAll(l => l.Contains("Render not sent")).Count, string.Join("\n", lines));
                }
            }
        }

        [Test]
        public void WithoutRenderingLeadTheCommandItselfMovesNoFasterThanMaxRate()
        {
            using (var r = new LeadRig(lead: false))
            {
                Settle(r, 200);
                var lead = Four(r.ModelA[0] + 80);
                double before = r.A[0];
                Assert.AreEqual(CommandKind.Slewing, r.Frame(lead, lead, Dt));
                Assert.AreEqual(before + Rate * Dt, r.A[0], 1e-9, "cut to MaxRate x dt");
                Assert.IsFalse(r.Session.LeadBounded);
            }
        }

        [Test]
        public void TheValvesTimeConstantComesFromTheServiceWhenNotSet()
        {
            foreach (var actuator in new[] { "\"valve_time_constant\": 0.04, ", "" })
            {
                using (var r = new LeadRig(tau: 0))
                {
                    r.Session.Tick(SupplyRangeTests.Request());
                    Assert.AreEqual(1, r.Http.Sent.Count, "GET /v1/model first");
                    r.Http.Last.Answer("{\"actuator\": {" + actuator + "\"valve_max_rate\": 3000.0, \"pressure_min\": 0.0, \"pressure_max\": 600.0}}");
                    r.Session.Tick(SupplyRangeTests.Request());
                    if (actuator.Length > 0)
                        Assert.AreEqual(0.04, r.Session.ValveTimeConstant, 0.0);
                    else
                    {
                        Assert.IsNaN(r.Session.ValveTimeConstant);
                        StringAssert.Contains("ValveTimeConstant", r.Session.LastError, "says what to set");
                        Assert.AreEqual(0, r.Socket.Messages.Count, "no plan without the lead's bound");
                    }
                }
            }
        }

        [Test]
        public void AValveTimeConstantOutsideItsRangeIsRefused()
        {
            foreach (var bad in new[] { double.NaN, -0.01, 0.2, 1.5, double.PositiveInfinity })
            {
                var problems = SettingsCheck.SessionProblems(new SessionOptions { ValveTimeConstant = bad });
                Assert.IsTrue(problems.Exists(p => p.Contains("ValveTimeConstant")), bad.ToString());
            }
            Assert.IsEmpty(SettingsCheck.SessionProblems(new SessionOptions { ValveTimeConstant = 0.03 }));
        }
    }
}
