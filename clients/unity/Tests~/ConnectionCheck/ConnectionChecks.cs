// Runtime/ConnectionCheck.cs (what Window > Exoserve > Test connection shows) against live
// services: one without a key, one with a key (given right and wrong), and an address where
// nothing listens. Usage: mono check.exe OPEN_URL KEYED_URL KEY DEAD_URL. Exit code 0 only if
// every check passes.
using System;
using System.Linq;
using System.Threading;
using Exoserve;

public static class ConnectionChecks
{
    static int failures, passes;

    static void Check(string name, bool ok, ConnectionCheck c)
    {
        Console.WriteLine((ok ? "PASS " : "FAIL ") + name + (ok ? "" : ": " + string.Join(" | ", c.Lines())));
        if (ok) passes++;
        else failures++;
    }

    static ConnectionCheck Run(string url, string key, Arm arm = Arm.Right)
    {
        var client = new ExoserveClient(url, key, 5.0);
        var check = new ConnectionCheck(client, arm, 5);
        var until = DateTime.UtcNow.AddSeconds(120);
        while (!check.Done && DateTime.UtcNow < until)
        {
            check.Step();
            Thread.Sleep(2);
        }
        foreach (var line in check.Lines()) Console.WriteLine("INFO " + line);
        check.Dispose();
        client.Dispose();
        return check;
    }

    public static int Main(string[] args)
    {
        var open = Run(args[0], null);
        Check("an open service: health, key and model pass", open.Done && open.Passed, open);
        Check("five round trips timed, median and worst > 0 ms",
              open.RoundTripsMs.Count == 5 && open.RoundTripMedianMs > 0 && open.RoundTripMaxMs >= open.RoundTripMedianMs,
              open);
        Check("the health line shows the round trip, the model line the arms and the valve rate",
              open.Health.Detail.Contains("median") && open.Model.Detail.Contains("arms")
              && open.Model.Detail.Contains("kPa/s") && open.Key.Detail == "none sent, none needed", open);

        var keyed = Run(args[1], args[2], Arm.Left);
        Check("a keyed service with its key: every check passes (the left arm too)", keyed.Passed && keyed.Key.Detail == "accepted",
              keyed);

        var wrong = Run(args[1], "not-the-key");
        Check("a wrong key: health passes, the key fails saying what to set, the model is not checked",
              wrong.Health.Outcome == CheckOutcome.Passed && wrong.Key.Outcome == CheckOutcome.Failed
              && wrong.Key.Detail.Contains("--api-key") && wrong.Model.Outcome == CheckOutcome.Failed, wrong);

        var dead = Run(args[3], null);
        Check("nothing listening: health fails saying so, nothing else is checked",
              dead.Done && dead.Health.Outcome == CheckOutcome.Failed && dead.Health.Detail.Contains("no answer")
              && dead.Key.Outcome == CheckOutcome.Failed && dead.RoundTripsMs.Count == 0, dead);

        Console.WriteLine((failures == 0 ? "ALL PASSED " : "FAILED ") + passes + " passed, " + failures + " failed");
        return failures == 0 ? 0 : 1;
    }
}
