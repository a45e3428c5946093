// Runs the NUnit tests of Tests/Runtime outside Unity: every [Test] method of every [TestFixture]
// class in the assembly given, with NUnit's own Assert (the nunit.framework.dll Mono has: NUnit
// 2.6 on Debian; the tests use the API NUnit 2.6 and Unity's NUnit 3.5 share). Prints a PASS or
// FAIL line per test and "N passed, N failed"; the exit code is 0 only when every test passed.
// Usage: mono runner.exe tests.dll
using System;
using System.Linq;
using System.Reflection;

public static class Runner
{
    static bool Has(MemberInfo m, string attribute)
    {
        return m.GetCustomAttributes(true).Any(a => a.GetType().Name == attribute + "Attribute");
    }

    public static int Main(string[] args)
    {
        var assembly = Assembly.LoadFrom(args[0]);
        int passed = 0, failed = 0;
        foreach (var type in assembly.GetTypes().Where(t => Has(t, "TestFixture")).OrderBy(t => t.FullName))
        {
            var methods = type.GetMethods(BindingFlags.Public | BindingFlags.Instance);
            foreach (var test in methods.Where(m => Has(m, "Test")).OrderBy(m => m.Name))
            {
                object fixture = Activator.CreateInstance(type);
                try
                {
                    foreach (var setUp in methods.Where(m => Has(m, "SetUp"))) setUp.Invoke(fixture, null);
                    test.Invoke(fixture, null);
                    foreach (var tearDown in methods.Where(m => Has(m, "TearDown"))) tearDown.Invoke(fixture, null);
                    Console.WriteLine("PASS " + type.Name + "." + test.Name);
                    passed++;
                }
                catch (TargetInvocationException e)
                {
                    Console.WriteLine("FAIL " + type.Name + "." + test.Name + ": " + e.InnerException.Message.Trim());
                    failed++;
                }
            }
        }
        Console.WriteLine(passed + " passed, " + failed + " failed");
        return failed == 0 && passed > 0 ? 0 : 1;
    }
}
