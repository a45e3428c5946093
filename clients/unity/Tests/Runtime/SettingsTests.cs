// SettingsCheck (what ExoserveSettings refuses), PlanPacer (the plan rate) and PlanDrawing (the
// ellipsoid drawn at runtime): plain C#, exact.
using System;
using NUnit.Framework;

namespace Exoserve.Tests
{
    [TestFixture]
    public class SettingsTests
    {
        [Test]
        public void TheDefaultsAreUsable()
        {
            Assert.AreEqual(0, SettingsCheck.Problems("http://127.0.0.1:8000", 0.5, 0, new SessionOptions()).Count);
            Assert.AreEqual(0, SettingsCheck.Problems("https://lab-pc:8443", 0.5, 60, new SessionOptions()).Count);
        }

        [Test]
        public void APlanRateThatWouldMakeEveryPlanStaleIsRefused()
        {
            var problems = SettingsCheck.Problems("http://127.0.0.1:8000", 0.5, 2, new SessionOptions());
            Assert.AreEqual(1, problems.Count);
            StringAssert.Contains("StaleAfterSeconds", problems[0]);
        }

        [Test]
        public void SettingsThatDefeatTheSafeCommandAreRefused()
        {
            Assert.AreEqual(1, SettingsCheck.Problems("http://h:1", 0.5, 0, new SessionOptions { SafeRampKPaPerSecond = 0 }).Count);
            Assert.AreEqual(1, SettingsCheck.Problems("http://h:1", 0.5, 0, new SessionOptions { SafeAfterSeconds = 0.1 }).Count);
            // an infinite time passed both checks: the last plan held for ever, never Safe
            Assert.AreEqual(1, SettingsCheck.Problems("http://h:1", 0.5, 0, new SessionOptions { SafeAfterSeconds = double.PositiveInfinity }).Count);
            Assert.AreEqual(2, SettingsCheck.Problems("http://h:1", 0.5, 0,
                new SessionOptions { StaleAfterSeconds = double.PositiveInfinity, SafeAfterSeconds = double.PositiveInfinity }).Count);
            Assert.Throws<ArgumentOutOfRangeException>(() => new PlanSession(
                new ExoserveClient("http://127.0.0.1:9"), new SessionOptions { SafeAfterSeconds = double.PositiveInfinity }));
            Assert.AreEqual(1, SettingsCheck.Problems("http://h:1", 0.5, 0, new SessionOptions { SafePressure = double.NaN }).Count);
            Assert.AreEqual(1, SettingsCheck.Problems("ws://h:1", 0.5, 0, new SessionOptions()).Count);
            Assert.AreEqual(1, SettingsCheck.Problems("http://h:1", 0, 0, new SessionOptions()).Count);
        }

        [Test]
        public void ThePacerLetsAPlanGoAtMostRateHzTimesASecond()
        {
            var p = new PlanPacer(50);
            Assert.IsTrue(p.Due(0));
            p.Sent(0);
            Assert.IsFalse(p.Due(0.019));
            Assert.IsTrue(p.Due(0.02));
            var free = new PlanPacer(0);
            free.Sent(1);
            Assert.IsTrue(free.Due(1));
        }
    }

    [TestFixture]
    public class DrawingTests
    {
        static PlanResponse Plan(double[][] k)
        {
            return new PlanResponse { Status = PlanStatus.Ok, CartesianStiffness = k };
        }

        [Test]
        public void TheEllipsoidIsTheEnergyEllipsoidOfThePlansStiffness()
        {
            var d = new PlanDrawing();
            // k = 100, 400, 900 N/m along x, y, z: semi-axes 0.1, 0.05, 0.0333 m for size 0.1 m
            d.Update(CommandKind.Plan, Plan(new[] { new double[] { 100, 0, 0 }, new double[] { 0, 400, 0 }, new double[] { 0, 0, 900 } }), 0.1);
            Assert.IsTrue(d.EllipsoidVisible && d.BandFresh);
            Assert.AreEqual(0.1, d.SemiAxes[0], 1e-12);
            Assert.AreEqual(0.05, d.SemiAxes[1], 1e-12);
            Assert.AreEqual(0.1 / 3, d.SemiAxes[2], 1e-12);
            // Unity's sphere mesh has radius 0.5: the scale is the diameter
            Assert.AreEqual(0.2, d.Scale[0], 1e-12);
            Assert.AreEqual(100.0, d.Stiffness[0], 1e-9);
            Assert.AreEqual(1.0, Math.Abs(d.Rotation[3]), 1e-9, "already the principal axes: no rotation");
        }

        [Test]
        public void NoEllipsoidWhenSafeOrUnstableAndTheBandWarnsUnlessPlan()
        {
            var d = new PlanDrawing();
            var k = new[] { new double[] { 100, 0, 0 }, new double[] { 0, 400, 0 }, new double[] { 0, 0, 900 } };
            d.Update(CommandKind.Hold, Plan(k), 0.1);
            Assert.IsTrue(d.EllipsoidVisible);
            Assert.IsFalse(d.BandFresh);
            d.Update(CommandKind.Safe, null, 0.1);
            Assert.IsFalse(d.EllipsoidVisible);
            var unstable = new[] { new double[] { -5, 0, 0 }, new double[] { 0, 400, 0 }, new double[] { 0, 0, 900 } };
            d.Update(CommandKind.Plan, Plan(unstable), 0.1);
            Assert.IsFalse(d.EllipsoidVisible);
        }

        [Test]
        public void TheEllipsoidIsWorkedOutOncePerPlan()
        {
            var d = new PlanDrawing();
            var plan = Plan(new[] { new double[] { 100, 0, 0 }, new double[] { 0, 400, 0 }, new double[] { 0, 0, 900 } });
            for (int i = 0; i < 5; i++) d.Update(CommandKind.Plan, plan, 0.1);
            Assert.AreEqual(1, d.Computed);
        }
    }
}
