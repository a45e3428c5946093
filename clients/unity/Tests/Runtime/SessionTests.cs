// PlanSession's safety rules, exactly: the command never steps up (leaving Safe it ramps at
// SafeRampKPaPerSecond, and no bundle ever moves faster than MaxRate: a far answer is slewed
// to), ages to Hold and then Safe from the clock alone, ramps down to SafePressure, and maps the
// service's statuses to what is commanded.
using System;
using NUnit.Framework;

namespace Exoserve.Tests
{
    [TestFixture]
    public class RampTests
    {
        static readonly double[] PA = { 300, 200, 100, 50 };
        static readonly double[] PB = { 250, 150, 120, 600 };

        [Test]
        public void BeforeAnyAnswerTheCommandIsSafeAtSafePressure()
        {
            using (var r = new TestRig(new SessionOptions { SafePressure = 20 }))
            {
                Assert.AreEqual(CommandKind.Safe, r.Read());
                for (int i = 0; i < 4; i++)
                {
                    Assert.AreEqual(20.0, r.A[i], 0.0);
                    Assert.AreEqual(20.0, r.B[i], 0.0);
                }
            }
        }

        [Test]
        public void TheFirstAnswerIsRampedToNotSteppedTo()
        {
            using (var r = new TestRig())
            {
                r.Step(PA, PB, 0.01);
                Assert.AreEqual(CommandKind.Ramp, r.Read());
                // 300 kPa/s for 10 ms: 3 kPa, every bundle, not the plan's 600
                for (int i = 0; i < 4; i++)
                {
                    Assert.AreEqual(3.0, r.A[i], 1e-9);
                    Assert.AreEqual(3.0, r.B[i], 1e-9);
                }
            }
        }

        [Test]
        public void TheRampReachesThePlanAtTheRateAndThenFollowsIt()
        {
            using (var r = new TestRig())
            {
                double worst = 0, before = 0;
                int steps = 0;
                while (r.Read() != CommandKind.Plan && steps < 1000)
                {
                    before = r.Max();
                    r.Step(PA, PB, 0.01);
                    worst = Math.Max(worst, Math.Abs(r.Max() - before));
                    steps++;
                }
                Assert.AreEqual(CommandKind.Plan, r.Read(), "never reached the plan");
                // 300 kPa/s until within one frame of MaxRate (3000 kPa/s x 10 ms = 30 kPa).
                Assert.LessOrEqual(worst, 30.0 + 1e-9, "a step larger than MaxRate x 10 ms");
                Assert.GreaterOrEqual(steps, 190, "570 kPa at 300 kPa/s takes 1.9 s (190 steps of 10 ms)");
                for (int i = 0; i < 4; i++)
                {
                    Assert.AreEqual(PA[i], r.A[i], 0.0);
                    Assert.AreEqual(PB[i], r.B[i], 0.0);
                }
            }
        }

        [Test]
        public void WithoutAnswersTheCommandRampsDownToSafePressure()
        {
            using (var r = new TestRig())
            {
                for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(PA, PB, 0.01);
                Assert.AreEqual(CommandKind.Plan, r.Read());
                r.Session.Tick(r.Request);  // a request that is never answered
                r.Now += 0.5 + 0.1;          // past SafeAfterSeconds by 0.1 s
                Assert.AreEqual(CommandKind.Safe, r.Read());
                double top = r.Max();
                Assert.Greater(top, 0.0, "it ramps, it does not drop in one read either");
                r.Now += 1.0;
                Assert.AreEqual(Math.Max(0, top - 300.0), r.Max(), 1e-9, "300 kPa/s down");
                r.Now += 10.0;
                Assert.AreEqual(0.0, r.Max(), 0.0);
            }
        }
    }

    [TestFixture]
    public class SlewTests
    {
        static readonly double[] P = { 100, 100, 100, 100 };
        static readonly double[] Far = { 600, 600, 600, 600 };

        [Test]
        public void AFarAnswerWhileFollowingIsSlewedToAtMaxRate()
        {
            using (var r = new TestRig())
            {
                for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(P, P, 0.01);
                Assert.AreEqual(CommandKind.Plan, r.Read());
                int frames = 0;
                double before = r.Max(), worst = 0;
                while (r.Read() != CommandKind.Plan || frames == 0)
                {
                    r.Step(Far, Far, 0.01);
                    Assert.AreNotEqual(CommandKind.Ramp, r.Read(), "the gentle ramp is only for leaving Safe");
                    if (r.Read() != CommandKind.Plan) Assert.AreEqual(CommandKind.Slewing, r.Read());
                    worst = Math.Max(worst, Math.Abs(r.Max() - before));
                    before = r.Max();
                    frames++;
                    Assert.Less(frames, 100);
                }
                Assert.LessOrEqual(worst, 30.0 + 1e-9, "3000 kPa/s x 10 ms");
                Assert.AreEqual(500.0 / 30.0, frames, 1.0, "500 kPa at 30 kPa a frame");
            }
        }

        [Test]
        public void MaxRateIsTheServicesValveRateWhenNotSet()
        {
            using (var r = new TestRig(new SessionOptions { MaxRate = 0 }))
            {
                r.Session.Tick(r.Request);
                StringAssert.EndsWith("/v1/model", r.Http.Last.Url, "the model first: no plan before the rate is known");
                Assert.IsNaN(r.Session.MaxRate);
                r.Http.Last.Answer("{\"actuator\": {\"valve_max_rate\": 1500.0, \"pressure_min\": 0.0, \"pressure_max\": 600.0}}");
                r.Now += 0.01;
                r.Session.Tick(r.Request);
                Assert.AreEqual(1500.0, r.Session.MaxRate, 0.0);
                Assert.IsTrue(r.Session.MaxRateFromService);
                StringAssert.EndsWith("/v1/plan", r.Http.Last.Url);
            }
            using (var r = new TestRig(new SessionOptions { MaxRate = 800, PressureMax = 600 }))
            {
                r.Session.Tick(r.Request);
                StringAssert.EndsWith("/v1/plan", r.Http.Last.Url, "a rate and a supply set in the settings win: no fetch");
                Assert.AreEqual(800.0, r.Session.MaxRate, 0.0);
            }
        }
    }

    [TestFixture]
    public class StalenessTests
    {
        static readonly double[] P = { 100, 100, 100, 100 };

        static TestRig Following()
        {
            var r = new TestRig();
            for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(P, P, 0.01);
            Assert.AreEqual(CommandKind.Plan, r.Read());
            return r;
        }

        [Test]
        public void HoldThenSafeAreReadFromTheClockWithoutATick()
        {
            using (var r = Following())
            {
                r.Session.Tick(r.Request);  // goes out, never answered
                double sentAt = r.Now;
                r.Now = sentAt + 0.24;
                Assert.AreEqual(CommandKind.Plan, r.Read(), "0.24 s: still fresh");
                r.Now = sentAt + 0.26;
                Assert.AreEqual(CommandKind.Hold, r.Read(), "past StaleAfterSeconds (0.25 s)");
                Assert.AreEqual(100.0, r.A[0], 0.0, "Hold keeps the plan's pressures");
                r.Now = sentAt + 0.51;
                Assert.AreEqual(CommandKind.Safe, r.Read(), "past SafeAfterSeconds (0.5 s)");
                Assert.IsNull(r.Session.CommandPlan);
            }
        }

        [Test]
        public void ConnectionStatesFollowTheLinkAndTheAnswersAge()
        {
            using (var r = Following())
            {
                Assert.AreEqual(ConnectionState.Connected, r.Session.State);
                r.Session.Tick(r.Request);
                r.Now += 0.3;
                Assert.AreEqual(ConnectionState.Stale, r.Session.State);
                r.Http.Last.Fail("connection refused");
                r.Session.Tick(r.Request);
                Assert.AreEqual(ConnectionState.Disconnected, r.Session.State);
                StringAssert.Contains("connection refused", r.Session.LastError);
            }
        }

        [Test]
        public void AFaultMakesTheCommandSafeAtOnceAndTheNextPlanIsRampedTo()
        {
            using (var r = Following())
            {
                r.Session.Fault(new InvalidOperationException("jointAngles has 3 entries"));
                Assert.AreEqual(CommandKind.Safe, r.Read());
                StringAssert.Contains("jointAngles", r.Session.LastError);
                r.Step(P, P, 0.01);
                Assert.AreNotEqual(CommandKind.Plan, r.Read(), "from a fault: a ramp, not a step");
            }
        }
    }

    [TestFixture]
    public class StatusTests
    {
        static readonly double[] P = { 50, 60, 70, 80 };

        [Test]
        public void EveryStatusOfTheContractReadsAsItsEnum()
        {
            var wire = new[] { "ok", "saturated_low", "saturated_high", "infeasible", "approximate", "unstable", "timed_out" };
            var expected = new[]
            {
                PlanStatus.Ok, PlanStatus.SaturatedLow, PlanStatus.SaturatedHigh, PlanStatus.Infeasible,
                PlanStatus.Approximate, PlanStatus.Unstable, PlanStatus.TimedOut,
            };
            for (int i = 0; i < wire.Length; i++)
            {
                Assert.AreEqual(expected[i], (PlanStatus)ContractEnumConverter.FromWire(typeof(PlanStatus), wire[i]), wire[i]);
                Assert.AreEqual(wire[i], ContractEnumConverter.Wire(expected[i]));
            }
        }

        [Test]
        public void AStatusOfANewerServiceReadsUnknownWithoutFailing()
        {
            var answer = Newtonsoft.Json.JsonConvert.DeserializeObject<PlanResponse>(TestRig.Answer("status_of_2030", P, P));
            Assert.AreEqual(PlanStatus.Unknown, answer.Status);
            Assert.AreEqual(80.0, answer.PressureA[3], 0.0);
        }

        [Test]
        public void PlansWithPressuresAreCommandedWhateverTheirStatus()
        {
            foreach (var status in new[] { "saturated_low", "saturated_high", "approximate", "timed_out", "infeasible" })
            {
                using (var r = new TestRig())
                {
                    for (int i = 0; i < 300 && r.Read() != CommandKind.Plan; i++) r.Step(P, P, 0.01, status);
                    Assert.AreEqual(CommandKind.Plan, r.Read(), status);
                    Assert.AreEqual(status, ContractEnumConverter.Wire(r.Session.CommandPlan.Status));
                }
            }
        }

        [Test]
        public void AnAnswerWithoutPressuresIsNotCommanded()
        {
            using (var r = new TestRig())
            {
                r.Step(null, null, 0.01, "timed_out");
                Assert.AreEqual(CommandKind.Safe, r.Read());
                Assert.IsNull(r.Session.CommandPlan);
                Assert.AreEqual(1, r.Session.Answered);
            }
        }

        [Test]
        public void ARefusedRequestSendsNoCommandAndSaysWhy()
        {
            using (var r = new TestRig())
            {
                r.Session.Tick(r.Request);
                r.Http.Last.Refuse(422, "q[2] = 1.7 rad is outside its actuation range");
                r.Now += 0.01;
                r.Session.Tick(r.Request);
                Assert.AreEqual(CommandKind.Safe, r.Read());
                StringAssert.Contains("actuation range", r.Session.LastError);
            }
        }
    }
}
