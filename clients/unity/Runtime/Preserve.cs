// Keeps the JSON models alive under IL2CPP's managed code stripping. Json.NET creates the models
// and their converters by reflection, which the Unity linker cannot follow, so at a higher
// stripping level it could remove a constructor or a whole class and a plan would fail to read
// on the device only. The linker honours any attribute named PreserveAttribute, whatever its
// namespace, so the core keeps compiling without UnityEngine. Runtime/link.xml preserves the
// whole assembly as well, where Unity reads link.xml files (see the README's IL2CPP section).
using System;

[assembly: Exoserve.Preserve]

namespace Exoserve
{
    /// <summary>Tells the Unity linker not to strip what it marks (the same effect as
    /// UnityEngine.Scripting.PreserveAttribute).</summary>
    [AttributeUsage(AttributeTargets.All, Inherited = false)]
    internal sealed class PreserveAttribute : Attribute
    {
    }
}
